#include "tests/sim/render_mesh.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

#include "tests/sim/io.h"
#include "tests/sim/platforms.h"
#include "tests/sim/render.h"

namespace citymesh::sim {

namespace fs = std::filesystem;

namespace {

Platform ParsePlatform(const std::string& s) {
  if (s == "aerial") return Platform::kAerial;
  if (s == "mms") return Platform::kMms;
  if (s == "backpack") return Platform::kBackpack;
  throw std::invalid_argument("unknown platform '" + s + "'");
}

double ParseIsoTime(const std::string& t) {
  // "YYYY-MM-DDTHH:MM:SS(.fff)Z"
  if (t.size() < 20) throw std::invalid_argument("bad time '" + t + "'");
  const double whole = ParseUtc(t.substr(0, 19) + "Z");
  double frac = 0;
  if (t.size() > 20 && t[19] == '.') frac = std::stod("0" + t.substr(19, t.size() - 20));
  return whole + frac;
}

}  // namespace

Scene SceneFromMesh(const std::string& file) {
  const PlyMesh mesh = ReadMesh(file);
  if (mesh.faces.empty()) throw std::invalid_argument(file + ": mesh has no faces");
  // Work in a local frame around the mesh so floats keep millimetres (DESIGN.md §4).
  Vec3 lo = mesh.vertices.front(), hi = lo;
  for (const Vec3& v : mesh.vertices) lo = lo.cwiseMin(v), hi = hi.cwiseMax(v);
  Scene scene;
  const bool projected = lo.head<2>().cwiseAbs().maxCoeff() > 1e5;
  scene.crs = projected ? "EPSG:2326" : "LOCAL";
  scene.origin = projected ? Vec3(((lo + hi) / 2).array().round()) : Vec3::Zero();
  scene.origin.z() = projected ? std::round(lo.z()) : 0.0;
  const Vec3& origin = scene.origin;
  for (const Vec3& v : mesh.vertices) scene.vertices.push_back(v - origin);
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    scene.faces.push_back(mesh.faces[f]);
    const int m = mesh.face_material[f];
    const Material mat = m >= 0 && m < static_cast<int>(Material::kCount)
                             ? static_cast<Material>(m)
                             : Material::kPlaster;  // untextured: procedural plaster
    scene.face_material.push_back(mat == Material::kPoster || mat == Material::kSignPlate ||
                                          mat == Material::kGcpTarget
                                      ? Material::kPlaster  // decals need the generator's table
                                      : mat);
    scene.face_param.push_back(static_cast<uint32_t>(f % 7) * 0x10101u);
    scene.face_region.push_back(Scene::kNoRegion);
    const Vec3 a = scene.vertices[mesh.faces[f][0]], b = scene.vertices[mesh.faces[f][1]],
               c = scene.vertices[mesh.faces[f][2]];
    const Vec3 n = (b - a).cross(c - a);
    scene.face_normal.push_back(n.norm() > 0 ? Vec3(n.normalized()) : Vec3::UnitZ());
  }
  if (!mesh.face_texture.empty()) {
    scene.textures = mesh.textures;
    scene.face_texture = mesh.face_texture;
    scene.face_uv_px = mesh.face_uv_px;
    // One level-0 texel's size on the surface (from the face's area in metres and in texels)
    // picks the mip level that matches a pixel footprint.
    scene.face_texel_m.resize(mesh.faces.size(), 0.f);
    for (size_t f = 0; f < mesh.faces.size(); ++f) {
      if (scene.face_texture[f] < 0) continue;
      const auto& t = mesh.face_uv_px[f];
      const Vec3 a = scene.vertices[mesh.faces[f][0]], b = scene.vertices[mesh.faces[f][1]],
                 c = scene.vertices[mesh.faces[f][2]];
      const double area_m2 = 0.5 * (b - a).cross(c - a).norm();
      const Vec2 e1 = t[1] - t[0], e2 = t[2] - t[0];
      const double area_px2 = 0.5 * std::abs(e1.x() * e2.y() - e1.y() * e2.x());
      scene.face_texel_m[f] =
          area_px2 > 0 ? static_cast<float>(std::sqrt(area_m2 / area_px2)) : 1e9f;
    }
  }
  scene.extent = {lo - origin, hi - origin};
  return scene;
}

int RenderMesh(const RenderMeshOptions& opt) {
  if (opt.mesh_file.empty() || opt.cameras_file.empty() || opt.out_dir.empty())
    throw std::invalid_argument("render needs --mesh, --cameras and --out");
  std::ifstream cf(opt.cameras_file);
  if (!cf) throw std::invalid_argument("cannot open --cameras " + opt.cameras_file);
  const nlohmann::json cams = nlohmann::json::parse(cf);
  if (!cams.contains("sensors") || !cams.contains("images"))
    throw std::invalid_argument(opt.cameras_file + ": needs 'sensors' and 'images'");
  const Scene scene = SceneFromMesh(opt.mesh_file);
  const Vec3 origin = scene.origin;
  const Tracer tracer(scene);
  DynamicSet empty;
  const Tracer::Dynamic dyn(tracer, empty);

  std::map<std::string, std::pair<Intrinsics, Platform>> sensors;
  for (const auto& s : cams["sensors"]) {
    Intrinsics k;
    k.width = s.at("width");
    k.height = s.at("height");
    k.fx = s.at("fx"), k.fy = s.at("fy"), k.cx = s.at("cx"), k.cy = s.at("cy");
    k.k1 = s.value("k1", 0.0), k.k2 = s.value("k2", 0.0), k.k3 = s.value("k3", 0.0);
    k.p1 = s.value("p1", 0.0), k.p2 = s.value("p2", 0.0);
    sensors[s.at("id")] = {k, ParsePlatform(s.value("platform", std::string("aerial")))};
  }
  int n = 0;
  for (const auto& im : cams["images"]) {
    const std::string sid = im.at("sensor");
    if (!sensors.count(sid)) throw std::invalid_argument("image uses unknown sensor " + sid);
    Camera cam;
    cam.k = sensors[sid].first;
    for (int k = 0; k < 3; ++k) {
      cam.pose.center[k] = im.at("center").at(k).get<double>() - origin[k];
      for (int c = 0; c < 3; ++c)
        cam.pose.world_from_cam(k, c) = im.at("world_from_cam").at(k).at(c).get<double>();
    }
    const std::string file = im.at("file");
    if (file.find("..") != std::string::npos || fs::path(file).is_absolute())
      throw std::invalid_argument("refusing image path '" + file + "'");
    const double t = im.contains("time") && im["time"].is_string()
                         ? ParseIsoTime(im["time"].get<std::string>())
                         : ParseUtc("2019-05-21T06:00:00Z");
    Look look = CampaignLook(sensors[sid].second, t);
    look.samples_per_pixel = opt.samples_per_pixel;
    look.textures_are_captured = opt.textures_are_captured;
    const RenderOutput r = RenderImage(tracer, dyn, cam, look, 0.3, opt.seed, n);
    std::vector<uchar> jpg;
    cv::imencode(".jpg", r.image, jpg, {cv::IMWRITE_JPEG_QUALITY, opt.jpeg_quality});
    fs::path dst = fs::path(opt.out_dir) / file;
    dst.replace_extension(".jpg");
    WriteFile(dst, jpg.data(), jpg.size());
    ++n;
  }
  return n;
}

}  // namespace citymesh::sim
