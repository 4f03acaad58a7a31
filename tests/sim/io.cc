#include "tests/sim/io.h"

#include <openssl/evp.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <stdexcept>

#include "tests/sim/texture.h"

namespace citymesh::sim {

std::string Sha256Hex(const void* data, size_t size) {
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  if (EVP_Digest(data, size, md, &len, EVP_sha256(), nullptr) != 1)
    throw std::runtime_error("SHA-256 failed");
  static const char* kHex = "0123456789abcdef";
  std::string out;
  for (unsigned i = 0; i < len; ++i) {
    out.push_back(kHex[md[i] >> 4]);
    out.push_back(kHex[md[i] & 15]);
  }
  return out;
}

void WriteFile(const std::filesystem::path& path, const void* data, size_t size) {
  std::filesystem::create_directories(path.parent_path());
  const std::filesystem::path tmp = path.string() + ".part";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) throw std::runtime_error("cannot write " + tmp.string());
    f.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
    if (!f) throw std::runtime_error("write failed: " + tmp.string());
  }
  std::filesystem::rename(tmp, path);
}

void WriteText(const std::filesystem::path& path, const std::string& text) {
  WriteFile(path, text.data(), text.size());
}

double Round(double v, int decimals) {
  const double s = std::pow(10.0, decimals);
  const double r = std::round(v * s) / s;
  return r == 0.0 ? 0.0 : r;  // no "-0.0" in JSON
}

namespace {
template <typename T>
void Put(std::string& buf, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  buf.append(b, sizeof(T));
}
}  // namespace

void WriteMeshPly(const std::filesystem::path& path, const Scene& s) {
  std::ostringstream h;
  h << "ply\nformat binary_little_endian 1.0\n";
  h << "comment citymesh-simulate true surface, block coordinates (EPSG:2326, metres)\n";
  h << "comment origin " << std::fixed << s.origin.x() << " " << s.origin.y() << " " << s.origin.z()
    << "\n";
  for (int m = 0; m < static_cast<int>(Material::kCount); ++m)
    h << "comment material " << m << " " << MaterialName(static_cast<Material>(m)) << "\n";
  for (size_t r = 0; r < s.regions.size(); ++r)
    h << "comment region " << r << " " << s.regions[r].name << "\n";
  h << "comment region 255 none\n";
  h << "element vertex " << s.vertices.size() << "\n";
  h << "property double x\nproperty double y\nproperty double z\n";
  h << "element face " << s.faces.size() << "\n";
  h << "property list uchar uint vertex_indices\nproperty uchar material\nproperty uchar region\n";
  h << "end_header\n";
  std::string buf = h.str();
  buf.reserve(buf.size() + s.vertices.size() * 24 + s.faces.size() * 15);
  for (const Vec3& v : s.vertices)
    for (int k = 0; k < 3; ++k) Put<double>(buf, v[k] + s.origin[k]);
  for (size_t f = 0; f < s.faces.size(); ++f) {
    Put<uint8_t>(buf, 3);
    for (int k = 0; k < 3; ++k) Put<uint32_t>(buf, s.faces[f][k]);
    Put<uint8_t>(buf, static_cast<uint8_t>(s.face_material[f]));
    Put<uint8_t>(buf, s.face_region[f]);
  }
  WriteFile(path, buf.data(), buf.size());
}

void WriteLidarPly(const std::filesystem::path& path, const std::vector<LidarPoint>& pts,
                   const Vec3& origin) {
  std::ostringstream h;
  h << "ply\nformat binary_little_endian 1.0\n";
  h << "comment citymesh-simulate reference LiDAR, block coordinates (EPSG:2326, metres)\n";
  h << "comment platform 1 = mms, 2 = backpack; range in metres; 5 mm range noise\n";
  h << "element vertex " << pts.size() << "\n";
  h << "property double x\nproperty double y\nproperty double z\n";
  h << "property uchar platform\nproperty float range\n";
  h << "end_header\n";
  std::string buf = h.str();
  buf.reserve(buf.size() + pts.size() * 29);
  for (const LidarPoint& p : pts) {
    for (int k = 0; k < 3; ++k) Put<double>(buf, p.p[k] + origin[k]);
    Put<uint8_t>(buf, p.platform);
    Put<float>(buf, p.range_m);
  }
  WriteFile(path, buf.data(), buf.size());
}

PlyMesh ReadPly(const std::filesystem::path& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open " + path.string());
  std::string line;
  std::getline(f, line);
  if (line.rfind("ply", 0) != 0) throw std::runtime_error(path.string() + ": not a PLY file");
  bool binary = false;
  struct Prop {
    std::string name, type, count_type;
    bool list = false;
  };
  struct Element {
    std::string name;
    size_t count = 0;
    std::vector<Prop> props;
  };
  std::vector<Element> elements;
  while (std::getline(f, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream ls(line);
    std::string kw;
    ls >> kw;
    if (kw == "format") {
      std::string fmt;
      ls >> fmt;
      if (fmt == "binary_little_endian")
        binary = true;
      else if (fmt != "ascii")
        throw std::runtime_error(path.string() + ": unsupported PLY format " + fmt);
    } else if (kw == "element") {
      Element e;
      ls >> e.name >> e.count;
      elements.push_back(e);
    } else if (kw == "property") {
      if (elements.empty()) throw std::runtime_error(path.string() + ": property before element");
      Prop p;
      std::string t;
      ls >> t;
      if (t == "list") {
        p.list = true;
        ls >> p.count_type >> p.type >> p.name;
      } else {
        p.type = t;
        ls >> p.name;
      }
      elements.back().props.push_back(p);
    } else if (kw == "end_header") {
      break;
    }
  }
  auto size_of = [&](const std::string& t) -> int {
    if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
    if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
    if (t == "int" || t == "uint" || t == "float" || t == "int32" || t == "uint32" ||
        t == "float32")
      return 4;
    if (t == "double" || t == "float64") return 8;
    throw std::runtime_error(path.string() + ": unknown PLY type " + t);
  };
  auto read_value = [&](const std::string& t) -> double {
    if (!binary) {
      double v;
      f >> v;
      return v;
    }
    char b[8];
    const int n = size_of(t);
    f.read(b, n);
    if (t == "char" || t == "int8") return static_cast<int8_t>(b[0]);
    if (t == "uchar" || t == "uint8") return static_cast<uint8_t>(b[0]);
    if (t == "short" || t == "int16") {
      int16_t v;
      std::memcpy(&v, b, 2);
      return v;
    }
    if (t == "ushort" || t == "uint16") {
      uint16_t v;
      std::memcpy(&v, b, 2);
      return v;
    }
    if (t == "int" || t == "int32") {
      int32_t v;
      std::memcpy(&v, b, 4);
      return v;
    }
    if (t == "uint" || t == "uint32") {
      uint32_t v;
      std::memcpy(&v, b, 4);
      return v;
    }
    if (t == "float" || t == "float32") {
      float v;
      std::memcpy(&v, b, 4);
      return v;
    }
    double v;
    std::memcpy(&v, b, 8);
    return v;
  };
  PlyMesh mesh;
  for (const Element& e : elements) {
    for (size_t i = 0; i < e.count; ++i) {
      Vec3 v = Vec3::Zero();
      int material = -1;
      std::vector<uint32_t> idx;
      for (const Prop& p : e.props) {
        if (p.list) {
          const size_t n = static_cast<size_t>(read_value(p.count_type));
          for (size_t k = 0; k < n; ++k) idx.push_back(static_cast<uint32_t>(read_value(p.type)));
        } else {
          const double val = read_value(p.type);
          if (p.name == "x")
            v.x() = val;
          else if (p.name == "y")
            v.y() = val;
          else if (p.name == "z")
            v.z() = val;
          else if (p.name == "material")
            material = static_cast<int>(val);
        }
      }
      if (!f) throw std::runtime_error(path.string() + ": truncated PLY data");
      if (e.name == "vertex") {
        mesh.vertices.push_back(v);
      } else if (e.name == "face") {
        for (size_t k = 1; k + 1 < idx.size(); ++k) {  // fan-triangulate polygons
          mesh.faces.push_back({idx[0], idx[k], idx[k + 1]});
          mesh.face_material.push_back(material);
        }
      }
    }
  }
  for (const auto& tri : mesh.faces)
    for (uint32_t i : tri)
      if (i >= mesh.vertices.size())
        throw std::runtime_error(path.string() + ": face index out of range");
  return mesh;
}

namespace {

// The image named by the last token of a map_Kd line (options such as -s or -bm come first).
std::string MapKdFile(const std::string& rest) {
  std::istringstream ls(rest);
  std::string tok, last;
  while (ls >> tok) last = tok;
  return last;
}

}  // namespace

PlyMesh ReadObj(const std::filesystem::path& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot open " + path.string());
  PlyMesh mesh;
  std::vector<Vec2> uvs;                   // vt records, OBJ convention (v up)
  std::map<std::string, int> mtl_texture;  // material name -> texture index, -1 untextured
  std::map<std::string, int> texture_of_file;
  int current_texture = -1;
  bool any_texture = false;
  auto load_mtl = [&](const std::filesystem::path& mtl_path) {
    std::ifstream m(mtl_path);
    if (!m) throw std::runtime_error(path.string() + ": cannot open mtllib " + mtl_path.string());
    std::string line, current;
    while (std::getline(m, line)) {
      if (!line.empty() && line.back() == '\r') line.pop_back();
      std::istringstream ls(line);
      std::string kw;
      ls >> kw;
      if (kw == "newmtl") {
        ls >> current;
        mtl_texture[current] = -1;
      } else if (kw == "map_Kd" && !current.empty()) {
        std::string rest;
        std::getline(ls, rest);
        const std::filesystem::path img = mtl_path.parent_path() / MapKdFile(rest);
        auto it = texture_of_file.find(img.string());
        if (it == texture_of_file.end()) {
          const cv::Mat bgr = cv::imread(img.string(), cv::IMREAD_COLOR);
          if (bgr.empty())
            throw std::runtime_error(mtl_path.string() + ": cannot read map_Kd " + img.string());
          mesh.textures.push_back(MakeTexture(bgr, img.string()));
          it = texture_of_file.emplace(img.string(), static_cast<int>(mesh.textures.size()) - 1)
                   .first;
        }
        mtl_texture[current] = it->second;
      }
    }
  };
  std::string line;
  int line_no = 0;
  while (std::getline(f, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream ls(line);
    std::string kw;
    ls >> kw;
    auto where = [&] { return path.string() + ":" + std::to_string(line_no) + ": "; };
    if (kw == "v") {
      Vec3 v;
      if (!(ls >> v.x() >> v.y() >> v.z())) throw std::runtime_error(where() + "bad vertex");
      mesh.vertices.push_back(v);
    } else if (kw == "vt") {
      Vec2 t;
      if (!(ls >> t.x() >> t.y())) throw std::runtime_error(where() + "bad texture coordinate");
      uvs.push_back(t);
    } else if (kw == "mtllib") {
      std::string rest;
      std::getline(ls, rest);
      const size_t b = rest.find_first_not_of(" \t");
      if (b != std::string::npos) load_mtl(path.parent_path() / rest.substr(b));
    } else if (kw == "usemtl") {
      std::string name;
      ls >> name;
      const auto it = mtl_texture.find(name);
      current_texture = it == mtl_texture.end() ? -1 : it->second;
    } else if (kw == "f") {
      std::vector<uint32_t> idx;
      std::vector<long> tidx;
      std::string tok;
      while (ls >> tok) {
        const long n = static_cast<long>(mesh.vertices.size());
        const long i = std::stol(tok.substr(0, tok.find('/')));
        const long k = i < 0 ? n + i : i - 1;
        if (k < 0 || k >= n) throw std::runtime_error(where() + "face index out of range");
        idx.push_back(static_cast<uint32_t>(k));
        const size_t slash = tok.find('/');
        long t = -1;
        if (slash != std::string::npos && slash + 1 < tok.size() && tok[slash + 1] != '/') {
          const long ti = std::stol(tok.substr(slash + 1));
          const long nt = static_cast<long>(uvs.size());
          t = ti < 0 ? nt + ti : ti - 1;
          if (t < 0 || t >= nt) throw std::runtime_error(where() + "texture index out of range");
        }
        tidx.push_back(t);
      }
      const bool textured = current_texture >= 0 &&
                            std::all_of(tidx.begin(), tidx.end(), [](long t) { return t >= 0; });
      for (size_t k = 1; k + 1 < idx.size(); ++k) {
        mesh.faces.push_back({idx[0], idx[k], idx[k + 1]});
        mesh.face_material.push_back(-1);
        mesh.face_texture.push_back(textured ? current_texture : -1);
        std::array<Vec2, 3> px{Vec2::Zero(), Vec2::Zero(), Vec2::Zero()};
        if (textured) {
          const Texture::Level& l0 = mesh.textures[current_texture].levels[0];
          const size_t corner[3] = {0, k, k + 1};
          for (int c = 0; c < 3; ++c) {
            const Vec2& t = uvs[tidx[corner[c]]];
            px[c] = Vec2(t.x() * l0.width, (1.0 - t.y()) * l0.height);  // OBJ's v points up
          }
          any_texture = true;
        }
        mesh.face_uv_px.push_back(px);
      }
    }
  }
  if (!any_texture) mesh.face_texture.clear(), mesh.face_uv_px.clear(), mesh.textures.clear();
  return mesh;
}

PlyMesh ReadMesh(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (ext == ".ply") return ReadPly(path);
  if (ext == ".obj") return ReadObj(path);
  if (ext == ".gltf" || ext == ".glb") return ReadGltf(path);
  throw std::invalid_argument(path.string() +
                              ": unsupported mesh format (use .ply, .obj, .gltf or .glb)");
}

}  // namespace citymesh::sim
