#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <map>
#include <numbers>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <set>

#include "worker/sfm/features/features.h"
#include "worker/sfm/features/test_texture.h"
#include "worker/sfm/matching/match.h"
#include "worker/sfm/matching/match_pair.h"
#include "worker/sfm/matching/pairs.h"

namespace citymesh::sfm {
namespace {
namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// A small piecewise-planar scene rendered by ray casting: ground z = 0, wall y = 10 (x ≤ 8) and
// wall x = 8 (y ≤ 10), each with its own band-limited random texture at 2 cm per texel.

// Square texture, coarsest scale 12 px.
cv::Mat Texture(int size, int seed) { return testing::Texture(size, size, seed, {1.5, 4.0, 12.0}); }

struct Scene {
  std::vector<cv::Mat> textures = {Texture(1024, 11), Texture(1024, 12), Texture(1024, 13)};
  static constexpr double kTexelM = 0.02;

  // Nearest surface hit along a ray: plane index and 2D plane coordinates in metres.
  std::optional<std::pair<int, Eigen::Vector2d>> Hit(const Eigen::Vector3d& c,
                                                     const Eigen::Vector3d& d,
                                                     Eigen::Vector3d* point = nullptr) const {
    double best = 1e18;
    std::optional<std::pair<int, Eigen::Vector2d>> hit;
    auto consider = [&](double t, int plane) {
      if (t <= 0.1 || t >= best) return;
      const Eigen::Vector3d p = c + t * d;
      if (plane == 1 && p.x() > 8) return;
      if (plane == 2 && p.y() > 10) return;
      if (plane != 0 && p.z() < 0) return;
      best = t;
      if (point) *point = p;
      if (plane == 0) hit = {{0, {p.x(), p.y()}}};
      if (plane == 1) hit = {{1, {p.x(), p.z()}}};
      if (plane == 2) hit = {{2, {p.y(), p.z()}}};
    };
    if (std::abs(d.z()) > 1e-9) consider(-c.z() / d.z(), 0);
    if (std::abs(d.y()) > 1e-9) consider((10 - c.y()) / d.y(), 1);
    if (std::abs(d.x()) > 1e-9) consider((8 - c.x()) / d.x(), 2);
    return hit;
  }

  cv::Mat Render(const Intrinsics& k, const Pose& pose) const {
    std::vector<cv::Mat> map_x(3), map_y(3);
    for (int p = 0; p < 3; ++p) {
      map_x[p] = cv::Mat(k.height, k.width, CV_32F, cv::Scalar(-1e6));
      map_y[p] = cv::Mat(k.height, k.width, CV_32F, cv::Scalar(-1e6));
    }
    for (int r = 0; r < k.height; ++r) {
      for (int c = 0; c < k.width; ++c) {
        const Eigen::Vector3d ray = WorldRayFromPixel(k, pose, {c + 0.5, r + 0.5});
        auto hit = Hit(pose.center, ray);
        if (!hit) continue;
        // Texel centres at integers (OpenCV); the texture repeats.
        const double u = std::fmod(hit->second.x() / kTexelM + 1e6, 1024.0);
        const double v = std::fmod(hit->second.y() / kTexelM + 1e6, 1024.0);
        map_x[hit->first].at<float>(r, c) = float(u);
        map_y[hit->first].at<float>(r, c) = float(v);
      }
    }
    cv::Mat image(k.height, k.width, CV_8U, cv::Scalar(128));
    for (int p = 0; p < 3; ++p) {
      cv::Mat warped;
      cv::remap(textures[p], warped, map_x[p], map_y[p], cv::INTER_LINEAR, cv::BORDER_WRAP);
      image.setTo(0, map_x[p] > -1e5);  // cleared, then filled by this plane
      cv::Mat part;
      warped.copyTo(part, map_x[p] > -1e5);
      image += part;
    }
    return image;
  }

  // Where the scene point seen at `pixel_a` in A appears in B (no occlusion test: the scene is
  // convex from the test cameras).
  std::optional<Eigen::Vector2d> Transfer(const Intrinsics& ka, const Pose& pa,
                                          const Intrinsics& kb, const Pose& pb,
                                          const Eigen::Vector2d& pixel_a) const {
    Eigen::Vector3d x;
    if (!Hit(pa.center, WorldRayFromPixel(ka, pa, pixel_a), &x)) return std::nullopt;
    return ProjectWorldPoint(kb, pb, x);
  }
};

Intrinsics TestIntrinsics() {
  Intrinsics k;
  k.width = 640;
  k.height = 480;
  const double p[] = {520, 521, 322.5, 238.0, -0.06, 0.01, 0, 0.0005, -0.0003};
  std::copy(std::begin(p), std::end(p), k.params);
  return k;
}

Pose LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - center).normalized();
  const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Pose pose;
  pose.world_from_cam.col(0) = x;
  pose.world_from_cam.col(1) = y;
  pose.world_from_cam.col(2) = z;
  pose.center = center;
  return pose;
}

void RelativePose(const Pose& a, const Pose& b, Eigen::Matrix3d* R, Eigen::Vector3d* t) {
  *R = b.world_from_cam.transpose() * a.world_from_cam;
  *t = b.world_from_cam.transpose() * (a.center - b.center);
}

const Scene& TheScene() {
  static const Scene* scene = new Scene;
  return *scene;
}

struct Rendered {
  Intrinsics k = TestIntrinsics();
  Pose pose;
  ImageFeatures features;
  cv::Mat image;
};

Rendered RenderView(const Pose& pose) {
  // Several tests use the same views; rendering is the slow part of these tests.
  static std::map<std::vector<double>, Rendered>* cache =
      new std::map<std::vector<double>, Rendered>;
  std::vector<double> key(pose.center.data(), pose.center.data() + 3);
  key.insert(key.end(), pose.world_from_cam.data(), pose.world_from_cam.data() + 9);
  if (auto it = cache->find(key); it != cache->end()) return it->second;
  Rendered r;
  r.pose = pose;
  r.image = TheScene().Render(r.k, pose);
  absl::StatusOr<ImageFeatures> f = ExtractFeatures({}, r.image, cv::Mat());
  EXPECT_TRUE(f.ok()) << f.status();
  r.features = *f;
  (*cache)[key] = r;
  return r;
}

struct Score {
  int matches = 0;
  int correct = 0;      // transfer error < 2 px
  int epipolar_ok = 0;  // epipolar error < 2 px under the true relative pose
};

Score ScoreMatches(const PairMatches& m, const Rendered& a, const Rendered& b) {
  Score s;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  RelativePose(a.pose, b.pose, &R, &t);
  for (const FeatureMatch& fm : m.matches) {
    ++s.matches;
    const Eigen::Vector2d pa = a.features.xy(fm.feature_a), pb = b.features.xy(fm.feature_b);
    auto transferred = TheScene().Transfer(a.k, a.pose, b.k, b.pose, pa);
    if (transferred && (*transferred - pb).norm() < 2.0) ++s.correct;
    if (t.norm() < 1e-9 || EpipolarErrorPx(a.k, b.k, R, t, pa, pb) < 2.0) ++s.epipolar_ok;
  }
  return s;
}

TEST(PairMatchingOptions, CheckNamesTheField) {
  PairMatchingOptions options;
  EXPECT_TRUE(options.Check().ok());
  options.max_ratio = 1.5;
  EXPECT_NE(options.Check().message().find("max_ratio"), absl::string_view::npos);
}

TEST(MatchPair, VerifiedMatchesAreCorrectUnderTruth) {
  const Rendered a = RenderView(LookAt({0, 0, 1.6}, {7, 9, 1.5}));
  const Rendered b = RenderView(LookAt({1.5, -0.4, 1.8}, {7.5, 9, 1.2}));
  PairMatchReport report;
  const PairMatches m = MatchPair({}, a.features, b.features, a.k, b.k, &report);
  EXPECT_EQ(report.model, PairModel::kEssential) << report.dropped;
  const Score s = ScoreMatches(m, a, b);
  std::cout << "putative " << report.putative << " ransac " << report.ransac_inliers << " final "
            << s.matches << " correct " << s.correct << " epipolar<2px " << s.epipolar_ok << "\n";
  EXPECT_GT(s.matches, 200) << "putative " << report.putative;
  EXPECT_GE(s.correct, 0.95 * s.matches);
  EXPECT_GE(s.epipolar_ok, 0.98 * s.matches);
  EXPECT_GE(s.matches, report.ransac_inliers);  // guided matching did not lose matches
  // One-to-one.
  std::set<uint32_t> used_a, used_b;
  for (const FeatureMatch& fm : m.matches) {
    EXPECT_TRUE(used_a.insert(fm.feature_a).second);
    EXPECT_TRUE(used_b.insert(fm.feature_b).second);
  }
  // Without guided matching there are fewer correct matches.
  PairMatchingOptions plain;
  plain.guided_matching = false;
  const Score p = ScoreMatches(MatchPair(plain, a.features, b.features, a.k, b.k), a, b);
  EXPECT_GT(s.correct, p.correct);
  EXPECT_GE(p.correct, 0.95 * p.matches);
}

TEST(MatchPair, PriorRejectsADisagreeingModel) {
  const Rendered a = RenderView(LookAt({0, 0, 1.6}, {7, 9, 1.5}));
  const Rendered b = RenderView(LookAt({1.5, -0.4, 1.8}, {7.5, 9, 1.2}));
  RelativePosePrior prior;
  RelativePose(a.pose, b.pose, &prior.rotation, &prior.translation);
  prior.max_rotation_error_deg = 1.0;
  prior.max_direction_error_deg = 5.0;
  PairMatchReport report;
  EXPECT_GT(MatchPair({}, a.features, b.features, a.k, b.k, &report, &prior).matches.size(), 200u);
  EXPECT_LT(report.rotation_error_deg, 1.0);
  EXPECT_EQ(report.rejected_models, 0);
  // A prior rotated by 10° about the vertical: every model disagrees.
  prior.rotation = prior.rotation * Eigen::AngleAxisd(0.17, Eigen::Vector3d::UnitY()).matrix();
  EXPECT_TRUE(MatchPair({}, a.features, b.features, a.k, b.k, &report, &prior).matches.empty());
  EXPECT_GE(report.rejected_models, 1);
  EXPECT_NE(report.dropped.find("initial orientation"), std::string::npos);
}

TEST(MatchPair, PureRotationIsVerifiedByHomography) {
  const Rendered a = RenderView(LookAt({0, 0, 1.6}, {7, 9, 1.5}));
  const Rendered b = RenderView(LookAt({0, 0, 1.6}, {9, 7.5, 2.0}));
  PairMatchReport report;
  const PairMatches m = MatchPair({}, a.features, b.features, a.k, b.k, &report);
  EXPECT_EQ(report.model, PairModel::kRotation) << report.dropped;
  const Score s = ScoreMatches(m, a, b);
  EXPECT_GT(s.matches, 100);
  EXPECT_GE(s.correct, 0.95 * s.matches);
}

TEST(MatchPair, UnrelatedImagesGiveNoMatches) {
  const Rendered a = RenderView(LookAt({0, 0, 1.6}, {7, 9, 1.5}));
  Rendered b;
  absl::StatusOr<ImageFeatures> f =
      ExtractFeatures({}, Texture(640, 99)(cv::Rect(0, 0, 640, 480)), cv::Mat());
  ASSERT_TRUE(f.ok());
  PairMatchReport report;
  const PairMatches m = MatchPair({}, a.features, *f, a.k, b.k, &report);
  EXPECT_TRUE(m.matches.empty());
  EXPECT_FALSE(report.dropped.empty());
}

// Real photographs: Strecha fountain-P11 images 4 and 5 (reduced to 1024 px for speed), true poses.
struct StrechaCamera {
  Intrinsics k;
  Pose pose;
};

std::optional<StrechaCamera> ReadStrechaCamera(const fs::path& path) {
  std::ifstream in(path);
  if (!in) return std::nullopt;
  Eigen::Matrix3d K, R;
  Eigen::Vector3d distortion, t;
  for (int r = 0; r < 3; ++r) in >> K(r, 0) >> K(r, 1) >> K(r, 2);
  in >> distortion.x() >> distortion.y() >> distortion.z();
  for (int r = 0; r < 3; ++r) in >> R(r, 0) >> R(r, 1) >> R(r, 2);
  in >> t.x() >> t.y() >> t.z();
  StrechaCamera cam;
  in >> cam.k.width >> cam.k.height;
  if (!in) return std::nullopt;
  // Strecha's K puts pixel centres at integers (OpenCV); block pixels are shifted by 0.5.
  cam.k.params[0] = K(0, 0);
  cam.k.params[1] = K(1, 1);
  cam.k.params[2] = K(0, 2) + 0.5;
  cam.k.params[3] = K(1, 2) + 0.5;
  cam.pose.world_from_cam = R;  // Strecha: P = K [Rᵀ | −Rᵀ t]
  cam.pose.center = t;
  return cam;
}

TEST(MatchPair, StrechaFountainAdjacentPairUnderTruePoses) {
  const char* source = std::getenv("CITYMESH_SOURCE_DIR");
  const fs::path dir =
      fs::path(source ? source : ".") / ".." / "shared" / "data" / "strecha" / "fountain-P11";
  if (!fs::exists(dir / "images" / "0004.jpg")) GTEST_SKIP() << "no Strecha data at " << dir;
  FeaturesOptions options;
  options.max_image_size_px = 1024;
  std::vector<StrechaCamera> cams;
  std::vector<ImageFeatures> features;
  for (const char* name : {"0004.jpg", "0005.jpg"}) {
    auto cam = ReadStrechaCamera(dir / "gt_dense_cameras" / (std::string(name) + ".camera"));
    ASSERT_TRUE(cam);
    cams.push_back(*cam);
    cv::Mat image = cv::imread((dir / "images" / name).string(), cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(image.empty());
    auto f = ExtractFeatures(options, image, cv::Mat());
    ASSERT_TRUE(f.ok());
    EXPECT_EQ(f->width, 3072);
    features.push_back(*f);
  }
  PairMatchReport report;
  const PairMatches m = MatchPair({}, features[0], features[1], cams[0].k, cams[1].k, &report);
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  RelativePose(cams[0].pose, cams[1].pose, &R, &t);
  int good = 0;
  for (const FeatureMatch& fm : m.matches) {
    // Keypoints are at full resolution, extracted at 1/3: 2 px here is 0.7 px of the extraction.
    good += EpipolarErrorPx(cams[0].k, cams[1].k, R, t, features[0].xy(fm.feature_a),
                            features[1].xy(fm.feature_b)) < 4.0;
  }
  std::cout << "fountain 4-5 at 1024 px: putative " << report.putative << " ransac "
            << report.ransac_inliers << " final " << m.matches.size() << " epipolar<4px " << good
            << "\n";
  EXPECT_GT(m.matches.size(), 300u) << report.dropped;
  EXPECT_GE(good, 0.95 * m.matches.size());
}

// ---------------------------------------------------------------------------------------------
// Pair selection on a synthetic block: a nadir aerial grid at 100 m over flat ground, and a street
// along x with cameras looking left (+y) and right (−y).

api::Block SyntheticBlock(int aerial_side, int stations) {
  api::Block block;
  block.name = "synthetic";
  block.crs = "LOCAL";
  auto sensor = [](const char* id, api::Platform platform) {
    api::Sensor s;
    s.id = id;
    s.platform = platform;
    s.width = 640;
    s.height = 480;
    s.fx = s.fy = 800;  // nadir footprint at 100 m: 80 × 60 m
    s.cx = 320;
    s.cy = 240;
    return s;
  };
  block.sensors = {sensor("uav", api::Platform::kAerial), sensor("mms", api::Platform::kMms)};
  for (int r = 0; r < aerial_side; ++r) {
    for (int c = 0; c < aerial_side; ++c) {
      api::Image image;
      image.file = "a_" + std::to_string(r) + "_" + std::to_string(c);
      image.sensor = "uav";
      image.center = {c * 40.0, r * 30.0 - 20, 100};
      image.world_from_cam =
          LookAt(image.center, image.center - Eigen::Vector3d(0, 0.001, 1)).world_from_cam;
      block.images.push_back(image);
    }
  }
  for (int s = 0; s < stations; ++s) {
    for (int side : {1, -1}) {
      api::Image image;
      image.file = "t_" + std::to_string(s) + (side > 0 ? "_left" : "_right");
      image.sensor = "mms";
      image.center = {s * 3.0, 0, 2.3};
      image.world_from_cam =
          LookAt(image.center, image.center + Eigen::Vector3d(0, side, 0)).world_from_cam;
      block.images.push_back(image);
    }
  }
  return block;
}

TEST(SelectPairs, NeighboursTrulyOverlapAndCountsAreBounded) {
  const api::Block block = SyntheticBlock(6, 30);
  PairSelectionOptions options;
  EXPECT_NEAR(GroundHeight(block, options), 0.0, 1e-9);
  const std::vector<CandidatePair> pairs = SelectPairs(block, options);
  std::map<int, int> degree;
  std::set<std::pair<int, int>> aerial_pairs;
  for (const CandidatePair& p : pairs) {
    ASSERT_LT(p.image_a, p.image_b);
    const api::Image& a = block.images[p.image_a];
    const api::Image& b = block.images[p.image_b];
    const Eigen::Vector3d d = b.center - a.center;
    if (p.kind == PairKind::kAerial) {
      ++degree[p.image_a];
      ++degree[p.image_b];
      aerial_pairs.insert({p.image_a, p.image_b});
      // Nadir footprints 80 × 60 m (x along the image's -y... both axes checked loosely).
      EXPECT_TRUE(std::abs(d.x()) < 80 && std::abs(d.y()) < 80) << a.file << " " << b.file;
      EXPECT_EQ(a.file[0], 'a');
      EXPECT_EQ(b.file[0], 'a');
    } else if (p.kind == PairKind::kTerrestrial) {
      ++degree[p.image_a];
      ++degree[p.image_b];
      EXPECT_EQ(a.file[0], 't');
      EXPECT_EQ(b.file[0], 't');
      // Same side of the street (opposite-facing cameras see different façades) and close.
      EXPECT_GT(a.world_from_cam.col(2).dot(b.world_from_cam.col(2)), 0.9)
          << a.file << " " << b.file;
      EXPECT_LT(d.norm(), 60.0);
    } else {
      const api::Image& aerial = a.file[0] == 'a' ? a : b;
      const api::Image& ground = a.file[0] == 'a' ? b : a;
      EXPECT_NE(aerial.file[0], ground.file[0]);
      // The aerial image sees the ground camera's surroundings.
      EXPECT_LT((aerial.center - ground.center).head<2>().norm(), 80.0);
    }
  }
  // Direct aerial neighbours (40 m along x: half overlap) are paired.
  EXPECT_TRUE(aerial_pairs.count({0, 1}));
  EXPECT_TRUE(aerial_pairs.count({7, 8}));
  for (int i = 0; i < int(block.images.size()); ++i) {
    const bool aerial = block.images[i].file[0] == 'a';
    const int cap =
        (aerial ? options.max_aerial_pairs_per_image : options.max_terrestrial_pairs_per_image) +
        options.min_pairs_per_image;
    EXPECT_LE(degree[i], cap) << block.images[i].file;
    EXPECT_GE(degree[i], 1) << block.images[i].file;
  }
}

TEST(SelectPairs, PairsGrowLinearly) {
  const api::Block small = SyntheticBlock(8, 50);
  const api::Block large = SyntheticBlock(16, 200);
  const PairSelectionOptions options;
  const double small_pairs = SelectPairs(small, options).size();
  const auto start = std::chrono::steady_clock::now();
  const double large_pairs = SelectPairs(large, options).size();
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double ratio_images = double(large.images.size()) / small.images.size();
  EXPECT_LT(large_pairs / small_pairs, 1.3 * ratio_images);
  EXPECT_LT(seconds, 20.0);
}

// ---------------------------------------------------------------------------------------------
TEST(RunMatch, WritesVerifiedPairsAndSummary) {
  const fs::path dir = fs::temp_directory_path() / ("citymesh_match_" + std::to_string(getpid()));
  const std::vector<Pose> poses = {LookAt({0, 0, 1.6}, {7, 9, 1.5}),
                                   LookAt({1.5, -0.4, 1.8}, {7.5, 9, 1.2}),
                                   LookAt({0, 0, 1.6}, {-7, -9, 1.5}),  // looks away: no pair
                                   LookAt({0.8, -0.2, 1.7}, {7.2, 9, 1.4})};  // textureless
  api::Block block;
  block.name = "t";
  block.crs = "LOCAL";
  api::Sensor sensor = TestIntrinsics().ToSensor(api::Sensor{});
  sensor.id = "mms";
  sensor.width = 640;  // ToSensor writes only the calibration
  sensor.height = 480;
  sensor.platform = api::Platform::kMms;
  block.sensors.push_back(sensor);
  for (size_t i = 0; i < poses.size(); ++i) {
    api::Image image;
    image.file = "images/" + std::to_string(i) + ".png";
    image.sensor = "mms";
    image.center = poses[i].center;
    image.world_from_cam = poses[i].world_from_cam;
    block.images.push_back(image);
    ImageFeatures features = RenderView(poses[i]).features;
    if (i == 3) features.keypoints.clear(), features.descriptors.clear();  // a blank image
    const fs::path path = dir / "features" / FeaturesArtifactName(image.file);
    fs::create_directories(path.parent_path());
    ASSERT_TRUE(WriteFeatures(path, features).ok());
  }
  MatchOptions options;
  options.pairs.ground_height_m = 0.0;
  RecordingProgress progress;
  absl::StatusOr<MatchSummary> summary =
      RunMatch(options, {&block, dir / "features", dir}, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  const KindSummary& t = summary->per_kind.at("terrestrial");
  EXPECT_EQ(t.verified_pairs, 1);
  EXPECT_GT(t.inliers_median, 200);
  // The blank image overlaps both others: its two pairs are tried and dropped, with the reason.
  EXPECT_EQ(t.matched_pairs, 3);
  EXPECT_EQ(t.dropped_by_reason,
            (std::map<std::string, int>{{"too few putative matches", 2}}));
  EXPECT_EQ(summary->ToJson()["per_kind"]["terrestrial"]["dropped_by_reason"]
                             ["too few putative matches"],
            2);
  EXPECT_EQ(summary->images_without_pair, 2);
  EXPECT_EQ(summary->images_without_pair_files,
            (std::vector<std::string>{"images/2.png", "images/3.png"}));
  absl::StatusOr<std::vector<PairMatches>> read = ReadMatches(dir / "matches.bin");
  ASSERT_TRUE(read.ok()) << read.status();
  ASSERT_EQ(read->size(), 1u);
  EXPECT_EQ((*read)[0].image_a, 0);
  EXPECT_EQ((*read)[0].image_b, 1);
  EXPECT_EQ((*read)[0].kind, PairKind::kTerrestrial);
  EXPECT_TRUE(fs::exists(dir / "match_pairs.json"));
  EXPECT_EQ(summary->ToJson()["per_kind"]["terrestrial"]["verified_pairs"], 1);

  // A missing features file is an error naming the image.
  fs::remove(dir / "features" / FeaturesArtifactName("images/1.png"));
  summary = RunMatch(options, {&block, dir / "features", dir / "out2"}, progress);
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message().find("images/1.png"), absl::string_view::npos);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::sfm
