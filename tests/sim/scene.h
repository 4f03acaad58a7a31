// The procedural Kowloon-Bay-like street block: static triangle geometry with per-face material,
// region and parameter, plus the semantic extras other parts need (roads for the car, walking
// paths for the backpack and pedestrians, GCP targets, façade planes, named regions).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "tests/sim/geometry.h"

namespace citymesh::sim {

enum class Material : uint8_t {
  kAsphalt,
  kRoadPaint,
  kSidewalkTiles,
  kCurb,
  kConcrete,
  kBrick,
  kMosaicTiles,
  kPlaster,
  kGlassCurtain,
  kRoof,
  kPoster,
  kMetal,
  kSignPlate,
  kUtilityBox,
  kTreeTrunk,
  kFoliage,
  kGcpTarget,
  kGrass,
  kCarPaint,     // moving cars
  kPerson,       // moving pedestrians
  kSkin,         // heads of pedestrians and of the backpack operator
  kRigVehicle,   // the MMS car itself
  kRigOperator,  // the backpack operator's clothes
  kCount
};
const char* MaterialName(Material m);

// A planar textured element with its own 2D frame: posters, sign plates and GCP targets. Faces
// that show a decal carry its index as their parameter.
struct Decal {
  Vec3 center, u_axis, v_axis;  // unit axes in the decal plane (u right, v up)
  double half_u = 0, half_v = 0;
  uint32_t seed = 0;  // pattern variation (poster layout, sign type)
};

struct Gcp {
  std::string id;
  std::string role;  // "control" | "check"
  Vec3 center;       // local frame, the centre of the checker target
  Vec3 normal;
  double size_m = 0;
  uint32_t decal = 0;
};

// An image texture of an external scene as a mip pyramid of linear-RGB texels (level 0 = full
// size, each next level half as large), so that a sample can match the pixel footprint instead of
// aliasing. Texel (x, y) of a level is rgb[3 * (y * width + x) + c], y down from the image top.
struct Texture {
  struct Level {
    int width = 0, height = 0;
    std::vector<float> rgb;
  };
  std::string name;  // the image file or glTF image it came from, for messages
  std::vector<Level> levels;
};

struct Region {
  std::string name, description;
  Box3 box;  // local frame
};

struct FacadePlane {
  int building = 0;
  Vec3 normal;                  // outward, horizontal
  std::array<Vec3, 4> corners;  // local frame, counter-clockwise seen from outside
  Material material = Material::kPlaster;
};

// A polyline with a ground height per vertex, along which something travels.
struct Path {
  std::vector<Vec3> points;  // local frame, z = walking / driving surface height
  double Length() const;
  // Point and unit tangent at arc length s (clamped to the path).
  Vec3 At(double s, Vec3* tangent = nullptr) const;
};

struct CarLane {
  Path path;         // lane centre line
  double speed_mps;  // along the path
};

// Preset-dependent size of the generated city.
struct SceneConfig {
  int blocks_x = 3, blocks_y = 3;  // city blocks; the special block sits at (sx, sy)
  int special_x = 1, special_y = 1;
  double pitch_m = 80.0;  // distance between road centre lines
  int cars_per_lane = 2;
  int pedestrians_per_sidewalk = 2;
  // Edge of the ground target on every generic lot's sidewalk. Survey offices size aerial targets
  // at 5-10 ground samples; 0.8 m suits the aerial GSD of tiny and small (0.15 m, 0.12 m).
  double lot_target_m = 0.8;
};

struct Scene {
  Vec3 origin;  // block-CRS coordinates of the local origin
  std::string crs = "EPSG:2326";
  std::vector<Vec3> vertices;
  std::vector<std::array<uint32_t, 3>> faces;
  std::vector<Material> face_material;
  std::vector<uint32_t> face_param;  // facade style seed, decal index, ...
  std::vector<uint8_t> face_region;  // index into regions, kNoRegion if none
  std::vector<Vec3> face_normal;     // unit, outward
  // Textured faces of external scenes (empty for the procedural city): per face the texture
  // index (-1 = procedural material), the texture coordinates of its corners in level-0 texels
  // of that texture (x right, y down), and the size on the surface of one level-0 texel.
  std::vector<Texture> textures;
  std::vector<int32_t> face_texture;
  std::vector<std::array<Vec2, 3>> face_uv_px;
  std::vector<float> face_texel_m;
  std::vector<Decal> decals;
  std::vector<Gcp> gcps;
  std::vector<Region> regions;
  std::vector<FacadePlane> facades;
  std::vector<Path> road_centres;    // MMS drives these
  std::vector<CarLane> car_lanes;    // moving cars
  std::vector<Path> sidewalk_paths;  // pedestrians and backpack
  Path alley_path;                   // from the sidewalk through the dog-leg alley to its end
  Box3 covered_alley;                // the part of the alley under the bridge
  Box3 extent;                       // the built-up area (for aerial planning)
  double pitch_m = 80;
  int cars_per_lane = 2;
  int pedestrians_per_sidewalk = 2;
  static constexpr uint8_t kNoRegion = 255;

  int RegionIndex(const std::string& name) const;
  // Ground (walking surface) height at a local xy: sidewalks are 15 cm above the road.
  double GroundHeight(double x, double y) const;
  std::vector<Box3> sidewalk_boxes;
};

Scene BuildScene(const SceneConfig& config, uint64_t seed);

}  // namespace citymesh::sim

namespace citymesh::sim {
// Geometry helpers for the per-image dynamic objects (cars, pedestrians, the rig itself), which
// reuse Scene as a plain triangle container.
void AppendOrientedBox(Scene* s, const Vec3& center, const Vec3& half, double yaw, Material m,
                       uint32_t param);
// `yaw` turns the (faceted) sphere with its owner, so a rig's head looks the same in every
// image of a camera fixed to it.
void AppendSphere(Scene* s, const Vec3& center, double radius, double yaw, Material m,
                  uint32_t param);
}  // namespace citymesh::sim
