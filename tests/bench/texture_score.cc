// citymesh-texture-score: texture fidelity (issue [E] Must show). Compares images rendered from
// a reconstruction (citymesh-simulate render) with the real images of the same cameras:
// luminance SSIM after normalising each image to unit σ and a common mean over its usable pixels
// (the platform mask), so exposure and the renderer's lighting level do not count, only
// structure. Prints one JSON object: per image SSIM, median and mean.
//
//   citymesh-texture-score --block BLOCK_DIR --cameras cams.json --rendered DIR
//                          [--coverage-mesh mesh.ply [--truth-mesh truth.ply --origin o.json]]
//                          [--reduce N] [--montage DIR]
//
// With --coverage-mesh (the reconstruction, same frame as cams.json), only pixels whose ray hits
// that mesh count, and with --truth-mesh (block CRS; minus origin.json's origin) only those
// where it hits within max(5 %, 0.2 m) of the true surface's distance: texture fidelity is about
// the surface that was reconstructed where it was reconstructed right; the mesh's holes (sky in
// the rendering, road in the photo) and misplaced parts are its geometry, scored by the evaluate
// stage, and would hide the texture's effect. The share of pixels kept is reported ("covered").
//
// cams.json lists the images (block "file" paths, as citymesh-simulate render takes them);
// BLOCK_DIR/<file> is the real image, DIR/<file with .jpg> the rendering; masks come from
// BLOCK_DIR/block.json (sensor masks). --montage writes real | rendered side by side.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "worker/dense/cloud/cloud.h"
#include "worker/sfm/model/camera.h"
#include "worker/texture/visibility.h"

namespace fs = std::filesystem;

namespace {

// SSIM's dynamic range L in units of the image σ: 255 grey levels over a typical σ of 51.
constexpr double kRange = 5.0;

// Luminance normalised to unit σ and a mean of L / 2 over `valid` (an 8-bit image remapped to
// mean 128, σ 51). The mean must not be 0: SSIM's luminance term (2 μx μy + C1) / (μx² + μy² +
// C1) is meant for non-negative signals, and with zero-mean images it swings from +1 to −1
// between windows whose local means are ±0.1 σ, which is noise, not structure. Pixels outside
// `valid` are set to L / 2 in both images, so SSIM windows straddling the border compare
// identical values there.
cv::Mat Normalised(const cv::Mat& bgr, const cv::Mat& valid) {
  cv::Mat grey, out;
  cv::cvtColor(bgr, grey, cv::COLOR_BGR2GRAY);
  grey.convertTo(out, CV_64F);
  cv::Scalar mean, sd;
  cv::meanStdDev(out, mean, sd, valid);
  out = (out - mean[0]) / std::max(sd[0], 1e-6) + kRange / 2;
  out.setTo(kRange / 2, valid == 0);
  return out;
}

// Mean SSIM (Gaussian window σ 1.5, 11 px) over the pixels of `valid`, with 8-bit SSIM's
// constants (0.01·L)², (0.03·L)² in the units of Normalised().
double Ssim(const cv::Mat& x, const cv::Mat& y, const cv::Mat& valid) {
  const double L = kRange, c1 = (0.01 * L) * (0.01 * L), c2 = (0.03 * L) * (0.03 * L);
  auto blur = [](const cv::Mat& m) {
    cv::Mat out;
    cv::GaussianBlur(m, out, cv::Size(11, 11), 1.5);
    return out;
  };
  const cv::Mat mx = blur(x), my = blur(y);
  const cv::Mat sxx = blur(x.mul(x)) - mx.mul(mx), syy = blur(y.mul(y)) - my.mul(my),
                sxy = blur(x.mul(y)) - mx.mul(my);
  cv::Mat num = (2 * mx.mul(my) + c1).mul(2 * sxy + c2);
  cv::Mat den = (mx.mul(mx) + my.mul(my) + c1).mul(sxx + syy + c2);
  cv::Mat map;
  cv::divide(num, den, map);
  return cv::mean(map, valid)[0];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app("texture fidelity: SSIM of rendered against real images");
  std::string block_dir, cameras, rendered, montage;
  app.add_option("--block", block_dir, "block folder (block.json, images, masks)")->required();
  app.add_option("--cameras", cameras, "cameras.json of the rendered images")->required();
  app.add_option("--rendered", rendered, "folder written by citymesh-simulate render")->required();
  app.add_option("--montage", montage, "write real | rendered images here");
  std::string coverage_mesh;
  int reduce = 4;
  app.add_option("--reduce", reduce,
                 "compare after area-downscaling by this factor (1 = full resolution)")
      ->check(CLI::Range(1, 16));
  app.add_option("--coverage-mesh", coverage_mesh, "score only pixels that see this mesh");
  double min_covered = 0;
  app.add_option("--min-covered", min_covered,
                 "images with a smaller share of scored pixels are listed, not in the median");
  std::string truth_mesh, origin_json;
  app.add_option("--truth-mesh", truth_mesh, "true surface (block CRS), with --origin");
  app.add_option("--origin", origin_json, "sfm/origin.json of the reconstruction");
  CLI11_PARSE(app, argc, argv);
  try {
    const nlohmann::json block =
        nlohmann::json::parse(std::ifstream(fs::path(block_dir) / "block.json"));
    const nlohmann::json cams = nlohmann::json::parse(std::ifstream(cameras));
    std::map<std::string, std::string> sensor_mask;
    for (const auto& s : block.at("sensors")) {
      if (s.contains("mask") && s["mask"].is_string()) sensor_mask[s["id"]] = s["mask"];
    }
    std::map<std::string, citymesh::sfm::Intrinsics> intrinsics;
    for (const auto& s : cams.at("sensors")) {
      citymesh::sfm::Intrinsics k;
      k.width = s.at("width");
      k.height = s.at("height");
      const char* names[9] = {"fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2"};
      for (int i = 0; i < 9; ++i) k.params[i] = s.value(names[i], 0.0);
      intrinsics[s.at("id")] = k;
    }
    std::unique_ptr<citymesh::texture::Visibility> visibility;
    if (!coverage_mesh.empty()) {
      auto mesh = citymesh::dense::ReadMeshPly(coverage_mesh);
      if (!mesh.ok()) throw std::runtime_error(std::string(mesh.status().message()));
      visibility = std::make_unique<citymesh::texture::Visibility>(*mesh);
    }
    std::unique_ptr<citymesh::texture::Visibility> truth;
    if (!truth_mesh.empty()) {
      auto mesh = citymesh::dense::ReadMeshPly(truth_mesh);
      if (!mesh.ok()) throw std::runtime_error(std::string(mesh.status().message()));
      const nlohmann::json o = nlohmann::json::parse(std::ifstream(origin_json)).at("origin");
      for (auto& v : mesh->vertices) v -= Eigen::Vector3d(o[0], o[1], o[2]);
      truth = std::make_unique<citymesh::texture::Visibility>(*mesh);
    }
    nlohmann::json per_image = nlohmann::json::array();
    std::vector<double> scores;
    for (const auto& im : cams.at("images")) {
      const std::string file = im.at("file");
      fs::path out = fs::path(rendered) / file;
      out.replace_extension(".jpg");
      const cv::Mat real = cv::imread((fs::path(block_dir) / file).string(), cv::IMREAD_COLOR);
      const cv::Mat render = cv::imread(out.string(), cv::IMREAD_COLOR);
      if (real.empty() || render.empty() || real.size() != render.size()) {
        std::fprintf(stderr, "%s: missing or size mismatch (real %s, rendered %s)\n", file.c_str(),
                     real.empty() ? "missing" : "ok", render.empty() ? "missing" : "ok");
        return 1;
      }
      cv::Mat valid(real.size(), CV_8U, cv::Scalar(255));
      auto it = sensor_mask.find(im.at("sensor"));
      if (it != sensor_mask.end()) {
        const cv::Mat m =
            cv::imread((fs::path(block_dir) / it->second).string(), cv::IMREAD_GRAYSCALE);
        if (m.size() == real.size()) valid = m == 255;
      }
      double covered = 1;
      if (visibility) {
        const citymesh::sfm::Intrinsics& k = intrinsics.at(im.at("sensor"));
        Eigen::Matrix3d world_from_cam;
        Eigen::Vector3d center;
        for (int r = 0; r < 3; ++r) {
          center[r] = im.at("center").at(r);
          for (int c = 0; c < 3; ++c) world_from_cam(r, c) = im.at("world_from_cam").at(r).at(c);
        }
        int hits = 0;
        for (int y = 0; y < real.rows; ++y) {
          for (int x = 0; x < real.cols; ++x) {
            const Eigen::Vector2d n = citymesh::sfm::NormalizedFromPixel(k, {x + 0.5, y + 0.5});
            const Eigen::Vector3d d =
                world_from_cam * Eigen::Vector3d(n.x(), n.y(), 1).normalized();
            const double t = visibility->FirstHit(center, d);
            bool hit = std::isfinite(t);
            if (hit && truth) {
              const double t_true = truth->FirstHit(center, d);
              hit = std::abs(t - t_true) <= std::max(0.05 * t_true, 0.2);
            }
            if (!hit) valid.at<uint8_t>(y, x) = 0;
            hits += hit;
          }
        }
        covered = double(hits) / (double(real.rows) * real.cols);
      }
      // Pixel-level noise (sensor noise, the simulator's procedural grain) is independent in
      // the photo and the rendering, and at full resolution SSIM measures mostly that: even
      // the true mesh rendered from the true pose scores ≈ 0.0–0.3 on tiny7. Compared after
      // area-downscaling, SSIM measures the texture's structure (bricks, windows, signs, road
      // marks) at the scale a portal shows it.
      cv::Mat real_r = real, render_r = render, valid_r = valid;
      if (reduce > 1) {
        const cv::Size size(real.cols / reduce, real.rows / reduce);
        cv::resize(real, real_r, size, 0, 0, cv::INTER_AREA);
        cv::resize(render, render_r, size, 0, 0, cv::INTER_AREA);
        cv::resize(valid, valid_r, size, 0, 0, cv::INTER_AREA);
        valid_r = valid_r == 255;
      }
      const double s = Ssim(Normalised(real_r, valid_r), Normalised(render_r, valid_r), valid_r);
      if (covered >= min_covered) scores.push_back(s);
      per_image.push_back(
          {{"image", file}, {"ssim", s}, {"covered", covered}, {"scored", covered >= min_covered}});
      if (!montage.empty()) {
        cv::Mat both;
        cv::hconcat(real, render, both);
        fs::path m = fs::path(montage) / file;
        m.replace_extension(".png");
        fs::create_directories(m.parent_path());
        cv::imwrite(m.string(), both);
      }
    }
    if (scores.empty()) {
      std::fprintf(stderr, "%s: no image to score\n", cameras.c_str());
      return 1;
    }
    std::vector<double> sorted = scores;
    std::sort(sorted.begin(), sorted.end());
    const size_t n = sorted.size();
    const double median = n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
    double mean = 0;
    for (double s : scores) mean += s / n;
    nlohmann::json j = {{"images", per_image.size()}, {"scored_images", n},
                        {"reduce", reduce},           {"ssim_median", median},
                        {"ssim_mean", mean},          {"per_image", per_image}};
    std::printf("%s\n", j.dump().c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "citymesh-texture-score: %s\n", e.what());
    return 1;
  }
  return 0;
}
