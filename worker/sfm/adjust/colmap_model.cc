#include "worker/sfm/adjust/colmap_model.h"

#include <fstream>
#include <iomanip>
#include <sstream>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace citymesh::sfm {
namespace {

absl::Status Finish(std::ofstream& out, const std::filesystem::path& path) {
  out.flush();
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", path.string()));
  return absl::OkStatus();
}

}  // namespace

absl::Status WriteColmapText(const Reconstruction& rec, const std::filesystem::path& dir,
                             const ColmapWriteOptions& options) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec)
    return absl::InternalError(absl::StrCat("cannot create ", dir.string(), ": ", ec.message()));
  const std::vector<ImageFeatures>* features = options.features;
  if (features && features->size() != rec.images.size()) {
    return absl::InvalidArgumentError(absl::StrCat("features: ", features->size(), " entries for ",
                                                   rec.images.size(), " images"));
  }

  // Points written: those with ≥ 2 observations in registered images (what COLMAP keeps).
  // points2d[image] = (xy, point id) in write order; point2d index per (point, observation).
  struct Entry {
    Eigen::Vector2d xy;
    int64_t point_id;
  };
  std::vector<std::vector<Entry>> points2d(rec.images.size());
  if (features) {
    for (size_t i = 0; i < rec.images.size(); ++i) {
      if (!rec.images[i].registered) continue;
      points2d[i].reserve((*features)[i].size());
      for (size_t f = 0; f < (*features)[i].size(); ++f)
        points2d[i].push_back({(*features)[i].xy(f), -1});
    }
  }
  std::vector<std::vector<ColmapTrackElement>> tracks(rec.points.size());
  std::vector<bool> written(rec.points.size(), false);
  for (size_t p = 0; p < rec.points.size(); ++p) {
    const Point3D& point = rec.points[p];
    int n = 0;
    for (const Observation& o : point.track) n += rec.images[o.image].registered ? 1 : 0;
    if (n < 2) continue;
    written[p] = true;
    const int64_t id = static_cast<int64_t>(p) + 1;
    for (const Observation& o : point.track) {
      if (!rec.images[o.image].registered) continue;
      int idx;
      if (features) {
        if (o.feature >= points2d[o.image].size()) {
          return absl::InvalidArgumentError(absl::StrCat("point ", p, ": feature ", o.feature,
                                                         " of image ", o.image, " out of range"));
        }
        idx = static_cast<int>(o.feature);
        points2d[o.image][idx].point_id = id;
      } else {
        idx = static_cast<int>(points2d[o.image].size());
        points2d[o.image].push_back({o.uv_px, id});
      }
      tracks[p].push_back({o.image + 1, idx});
    }
  }

  {
    const auto path = dir / "cameras.txt";
    std::ofstream out(path);
    out << std::setprecision(17);
    out << "# Camera list with one line of data per camera:\n"
        << "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        << "# Number of cameras: " << rec.sensors.size() << "\n";
    for (size_t s = 0; s < rec.sensors.size(); ++s) {
      const Intrinsics& k = rec.sensors[s].intrinsics;
      const double* p = k.params;
      // FULL_OPENCV order: fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6.
      out << s + 1 << " FULL_OPENCV " << k.width << " " << k.height << " " << p[0] << " " << p[1]
          << " " << p[2] << " " << p[3] << " " << p[4] << " " << p[5] << " " << p[7] << " " << p[8]
          << " " << p[6] << " 0 0 0\n";
    }
    if (absl::Status s = Finish(out, path); !s.ok()) return s;
  }
  {
    const auto path = dir / "images.txt";
    std::ofstream out(path);
    out << std::setprecision(17);
    size_t registered = 0, observations = 0;
    for (size_t i = 0; i < rec.images.size(); ++i) {
      if (!rec.images[i].registered) continue;
      ++registered;
      for (const Entry& e : points2d[i]) observations += e.point_id >= 0 ? 1 : 0;
    }
    out << "# Image list with two lines of data per image:\n"
        << "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        << "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        << "# Number of images: " << registered << ", mean observations per image: "
        << (registered ? static_cast<double>(observations) / registered : 0.0) << "\n";
    for (size_t i = 0; i < rec.images.size(); ++i) {
      const ReconImage& image = rec.images[i];
      if (!image.registered) continue;
      const Eigen::Matrix3d cam_from_world = image.pose.world_from_cam.transpose();
      Eigen::Quaterniond q(cam_from_world);
      q.normalize();
      if (q.w() < 0) q.coeffs() = -q.coeffs();  // COLMAP's habit: non-negative QW
      const Eigen::Vector3d t = -cam_from_world * image.pose.center;
      out << i + 1 << " " << q.w() << " " << q.x() << " " << q.y() << " " << q.z() << " " << t.x()
          << " " << t.y() << " " << t.z() << " " << image.sensor + 1 << " " << image.file << "\n";
      for (size_t e = 0; e < points2d[i].size(); ++e) {
        out << (e ? " " : "") << points2d[i][e].xy.x() << " " << points2d[i][e].xy.y() << " "
            << points2d[i][e].point_id;
      }
      out << "\n";
    }
    if (absl::Status s = Finish(out, path); !s.ok()) return s;
  }
  {
    const auto path = dir / "points3D.txt";
    std::ofstream out(path);
    out << std::setprecision(17);
    size_t count = 0, length = 0;
    for (size_t p = 0; p < rec.points.size(); ++p) {
      if (written[p]) ++count, length += tracks[p].size();
    }
    out << "# 3D point list with one line of data per point:\n"
        << "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        << "# Number of points: " << count
        << ", mean track length: " << (count ? static_cast<double>(length) / count : 0.0) << "\n";
    for (size_t p = 0; p < rec.points.size(); ++p) {
      if (!written[p]) continue;
      const Point3D& point = rec.points[p];
      out << p + 1 << " " << point.xyz.x() << " " << point.xyz.y() << " " << point.xyz.z() << " "
          << int{point.rgb[0]} << " " << int{point.rgb[1]} << " " << int{point.rgb[2]} << " "
          << point.error_px;
      for (const ColmapTrackElement& t : tracks[p])
        out << " " << t.image_id << " " << t.point2d_idx;
      out << "\n";
    }
    if (absl::Status s = Finish(out, path); !s.ok()) return s;
  }
  if (options.write_origin_json) {
    const auto path = dir / "origin.json";
    std::ofstream out(path);
    const nlohmann::json j = {{"crs", rec.crs},
                              {"origin", {rec.origin.x(), rec.origin.y(), rec.origin.z()}}};
    out << j.dump(2) << "\n";
    if (absl::Status s = Finish(out, path); !s.ok()) return s;
  }
  return absl::OkStatus();
}

Pose ColmapImage::ToPose() const {
  Pose pose;
  const Eigen::Matrix3d cam_from_world_r = cam_from_world.normalized().toRotationMatrix();
  pose.world_from_cam = cam_from_world_r.transpose();
  pose.center = -cam_from_world_r.transpose() * translation;
  return pose;
}

namespace {

// Calls `line_fn(stream, line_number)` for every non-comment, non-empty line.
template <typename Fn>
absl::Status ForEachLine(const std::filesystem::path& path, Fn line_fn) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path.string()));
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream s(line);
    if (!line_fn(s, in, number)) {
      return absl::InvalidArgumentError(absl::StrCat(path.string(), ":", number, ": malformed"));
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<ColmapModel> ReadColmapText(const std::filesystem::path& dir) {
  ColmapModel model;
  absl::Status status =
      ForEachLine(dir / "cameras.txt", [&](std::istringstream& s, std::ifstream&, int) {
        ColmapCamera c;
        if (!(s >> c.id >> c.model >> c.width >> c.height)) return false;
        double v;
        while (s >> v) c.params.push_back(v);
        model.cameras.push_back(std::move(c));
        return true;
      });
  if (!status.ok()) return status;
  status = ForEachLine(dir / "images.txt", [&](std::istringstream& s, std::ifstream& in, int) {
    ColmapImage image;
    double qw, qx, qy, qz;
    if (!(s >> image.id >> qw >> qx >> qy >> qz >> image.translation.x() >> image.translation.y() >>
          image.translation.z() >> image.camera_id >> image.name)) {
      return false;
    }
    image.cam_from_world = Eigen::Quaterniond(qw, qx, qy, qz);
    std::string points_line;
    if (!std::getline(in, points_line)) return false;  // the second line may be empty
    std::istringstream p(points_line);
    ColmapPoint2D pt;
    while (p >> pt.xy.x() >> pt.xy.y() >> pt.point3d_id) image.points2d.push_back(pt);
    model.images.push_back(std::move(image));
    return true;
  });
  if (!status.ok()) return status;
  status = ForEachLine(dir / "points3D.txt", [&](std::istringstream& s, std::ifstream&, int) {
    ColmapPoint3D point;
    if (!(s >> point.id >> point.xyz.x() >> point.xyz.y() >> point.xyz.z() >> point.rgb[0] >>
          point.rgb[1] >> point.rgb[2] >> point.error)) {
      return false;
    }
    ColmapTrackElement t;
    while (s >> t.image_id >> t.point2d_idx) point.track.push_back(t);
    model.points.push_back(std::move(point));
    return true;
  });
  if (!status.ok()) return status;
  return model;
}

}  // namespace citymesh::sfm
