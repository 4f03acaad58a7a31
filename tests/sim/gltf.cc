// glTF 2.0 scenes for --scene and `render --mesh`, read with tinygltf (Debian's libtinygltf, which
// also decodes the embedded PNG/JPEG images with stb_image).
#include <tiny_gltf.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cstring>
#include <functional>
#include <map>
#include <opencv2/core.hpp>
#include <stdexcept>

#include "tests/sim/io.h"
#include "tests/sim/texture.h"

namespace citymesh::sim {
namespace {

using Mat4 = Eigen::Matrix4d;

Mat4 NodeMatrix(const tinygltf::Node& n) {
  Mat4 m = Mat4::Identity();
  if (n.matrix.size() == 16) {
    for (int c = 0; c < 4; ++c)
      for (int r = 0; r < 4; ++r)
        m(r, c) = n.matrix[static_cast<size_t>(4 * c + r)];  // column-major
    return m;
  }
  Eigen::Affine3d t = Eigen::Affine3d::Identity();
  if (n.translation.size() == 3)
    t.translate(Vec3(n.translation[0], n.translation[1], n.translation[2]));
  if (n.rotation.size() == 4)  // glTF order x, y, z, w
    t.rotate(Eigen::Quaterniond(n.rotation[3], n.rotation[0], n.rotation[1], n.rotation[2])
                 .normalized());
  if (n.scale.size() == 3) t.scale(Vec3(n.scale[0], n.scale[1], n.scale[2]));
  return t.matrix();
}

// An accessor's elements as doubles, `components` per element (normalised integers scaled to
// [0, 1] or [-1, 1] as the spec says).
std::vector<double> ReadAccessor(const tinygltf::Model& model, int index, int components,
                                 const std::string& what) {
  if (index < 0 || index >= static_cast<int>(model.accessors.size()))
    throw std::runtime_error(what + ": accessor " + std::to_string(index) + " missing");
  const tinygltf::Accessor& a = model.accessors[static_cast<size_t>(index)];
  if (a.sparse.isSparse) throw std::runtime_error(what + ": sparse accessors are not supported");
  if (tinygltf::GetNumComponentsInType(static_cast<uint32_t>(a.type)) != components)
    throw std::runtime_error(what + ": accessor " + std::to_string(index) + " has " +
                             std::to_string(tinygltf::GetNumComponentsInType(a.type)) +
                             " components, expected " + std::to_string(components));
  std::vector<double> out(a.count * static_cast<size_t>(components), 0.0);
  if (a.bufferView < 0) return out;  // all zeros by the spec
  const tinygltf::BufferView& bv = model.bufferViews.at(static_cast<size_t>(a.bufferView));
  const tinygltf::Buffer& buf = model.buffers.at(static_cast<size_t>(bv.buffer));
  const int comp_size = tinygltf::GetComponentSizeInBytes(static_cast<uint32_t>(a.componentType));
  if (comp_size <= 0) throw std::runtime_error(what + ": bad component type");
  const size_t stride = bv.byteStride ? bv.byteStride : static_cast<size_t>(comp_size) * components;
  const size_t base = bv.byteOffset + a.byteOffset;
  if (a.count > 0 &&
      base + stride * (a.count - 1) + static_cast<size_t>(comp_size) * components > buf.data.size())
    throw std::runtime_error(what + ": accessor " + std::to_string(index) + " exceeds its buffer");
  for (size_t i = 0; i < a.count; ++i) {
    const unsigned char* p = buf.data.data() + base + stride * i;
    for (int c = 0; c < components; ++c) {
      const unsigned char* q = p + static_cast<size_t>(comp_size) * c;
      double v = 0;
      switch (a.componentType) {
        case TINYGLTF_COMPONENT_TYPE_FLOAT: {
          float f;
          std::memcpy(&f, q, 4);
          v = f;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_DOUBLE: {
          std::memcpy(&v, q, 8);
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE:
          v = a.normalized ? *q / 255.0 : *q;
          break;
        case TINYGLTF_COMPONENT_TYPE_BYTE:
          v = a.normalized ? std::max(static_cast<int8_t>(*q) / 127.0, -1.0)
                           : static_cast<int8_t>(*q);
          break;
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: {
          uint16_t s;
          std::memcpy(&s, q, 2);
          v = a.normalized ? s / 65535.0 : s;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_SHORT: {
          int16_t s;
          std::memcpy(&s, q, 2);
          v = a.normalized ? std::max(s / 32767.0, -1.0) : s;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: {
          uint32_t s;
          std::memcpy(&s, q, 4);
          v = s;
          break;
        }
        default:
          throw std::runtime_error(what + ": unsupported component type " +
                                   std::to_string(a.componentType));
      }
      out[i * static_cast<size_t>(components) + c] = v;
    }
  }
  return out;
}

}  // namespace

PlyMesh ReadGltf(const std::filesystem::path& path) {
  tinygltf::Model model;
  tinygltf::TinyGLTF loader;
  std::string err, warn;
  const bool binary = path.extension() == ".glb" || path.extension() == ".GLB";
  const bool ok = binary ? loader.LoadBinaryFromFile(&model, &err, &warn, path.string())
                         : loader.LoadASCIIFromFile(&model, &err, &warn, path.string());
  if (!ok) throw std::runtime_error(path.string() + ": cannot read glTF: " + err);
  for (const std::string& ext : model.extensionsRequired)
    if (ext == "KHR_draco_mesh_compression")
      throw std::runtime_error(path.string() +
                               ": Draco-compressed glTF is not supported by the simulator's "
                               "reader; export without Draco (or as OBJ/PLY)");
  const std::string name = path.string();
  PlyMesh mesh;
  std::map<int, int> texture_of_image;  // glTF image -> PlyMesh texture
  bool any_texture = false;
  // glTF's y-up to the simulator's z-up.
  Mat4 zup = Mat4::Zero();
  zup(0, 0) = 1, zup(1, 2) = -1, zup(2, 1) = 1, zup(3, 3) = 1;

  std::function<void(int, const Mat4&)> visit = [&](int node_index, const Mat4& parent) {
    const tinygltf::Node& node = model.nodes.at(static_cast<size_t>(node_index));
    const Mat4 world = parent * NodeMatrix(node);
    if (node.mesh >= 0) {
      const tinygltf::Mesh& m = model.meshes.at(static_cast<size_t>(node.mesh));
      for (const tinygltf::Primitive& prim : m.primitives) {
        if (prim.mode != TINYGLTF_MODE_TRIANGLES && prim.mode != -1) continue;  // points, lines
        const auto pos_it = prim.attributes.find("POSITION");
        if (pos_it == prim.attributes.end()) continue;
        const std::string what = name + ": mesh " + std::to_string(node.mesh);
        const std::vector<double> pos = ReadAccessor(model, pos_it->second, 3, what);
        const uint32_t first = static_cast<uint32_t>(mesh.vertices.size());
        const size_t nv = pos.size() / 3;
        for (size_t i = 0; i < nv; ++i) {
          const Eigen::Vector4d p =
              world * Eigen::Vector4d(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], 1.0);
          const Eigen::Vector4d z = zup * p;
          mesh.vertices.emplace_back(z.x(), z.y(), z.z());
        }
        std::vector<uint32_t> idx;
        if (prim.indices >= 0) {
          for (double v : ReadAccessor(model, prim.indices, 1, what))
            idx.push_back(static_cast<uint32_t>(v));
        } else {
          for (size_t i = 0; i < nv; ++i) idx.push_back(static_cast<uint32_t>(i));
        }
        // Base colour texture and its coordinate set.
        int texture = -1;
        std::vector<double> uv;
        if (prim.material >= 0) {
          const tinygltf::Material& mat = model.materials.at(static_cast<size_t>(prim.material));
          const tinygltf::TextureInfo& bct = mat.pbrMetallicRoughness.baseColorTexture;
          const auto uv_it = prim.attributes.find("TEXCOORD_" + std::to_string(bct.texCoord));
          if (bct.index >= 0 && uv_it != prim.attributes.end()) {
            const int image = model.textures.at(static_cast<size_t>(bct.index)).source;
            if (image >= 0) {
              auto it = texture_of_image.find(image);
              if (it == texture_of_image.end()) {
                const tinygltf::Image& img = model.images.at(static_cast<size_t>(image));
                if (img.image.empty() || img.bits != 8)
                  throw std::runtime_error(name + ": image " + std::to_string(image) + " ('" +
                                           img.uri + "') could not be decoded as 8-bit");
                const int type = CV_MAKETYPE(CV_8U, img.component);
                const cv::Mat view(img.height, img.width, type,
                                   const_cast<unsigned char*>(img.image.data()));
                mesh.textures.push_back(
                    MakeTexture(view, name + " image " + std::to_string(image), true));
                it = texture_of_image.emplace(image, static_cast<int>(mesh.textures.size()) - 1)
                         .first;
              }
              texture = it->second;
              uv = ReadAccessor(model, uv_it->second, 2, what);
            }
          }
        }
        for (size_t t = 0; t + 2 < idx.size(); t += 3) {
          for (int c = 0; c < 3; ++c)
            if (idx[t + c] >= nv) throw std::runtime_error(what + ": index out of range");
          mesh.faces.push_back({first + idx[t], first + idx[t + 1], first + idx[t + 2]});
          mesh.face_material.push_back(-1);
          std::array<Vec2, 3> px{Vec2::Zero(), Vec2::Zero(), Vec2::Zero()};
          if (texture >= 0) {
            const Texture::Level& l0 = mesh.textures[static_cast<size_t>(texture)].levels[0];
            for (int c = 0; c < 3; ++c)  // glTF's uv origin is the image's top-left corner
              px[c] = Vec2(uv[2 * idx[t + c]] * l0.width, uv[2 * idx[t + c] + 1] * l0.height);
            any_texture = true;
          }
          mesh.face_texture.push_back(texture);
          mesh.face_uv_px.push_back(px);
        }
      }
    }
    for (int child : node.children) visit(child, world);
  };
  std::vector<int> roots;
  if (!model.scenes.empty()) {
    const size_t s = model.defaultScene >= 0 ? static_cast<size_t>(model.defaultScene) : 0;
    roots = model.scenes.at(s).nodes;
  } else {  // no scene: every node that is nobody's child
    std::vector<bool> child(model.nodes.size(), false);
    for (const auto& n : model.nodes)
      for (int c : n.children) child.at(static_cast<size_t>(c)) = true;
    for (size_t i = 0; i < model.nodes.size(); ++i)
      if (!child[i]) roots.push_back(static_cast<int>(i));
  }
  for (int r : roots) visit(r, Mat4::Identity());
  if (!any_texture) mesh.face_texture.clear(), mesh.face_uv_px.clear(), mesh.textures.clear();
  return mesh;
}

}  // namespace citymesh::sim
