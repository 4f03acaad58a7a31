// `citymesh-simulate render`: renders any mesh (e.g. a reconstruction) from given cameras with
// the simulator's camera model and lighting, so texture tests can compare a reconstruction with
// images the pipeline never saw.
#pragma once

#include <string>

#include "tests/sim/scene.h"

namespace citymesh::sim {

struct RenderMeshOptions {
  std::string mesh_file;     // .ply (ascii or binary; float or double vertices) or .obj
  std::string cameras_file;  // truth/cameras.json or block.json (sensors + images)
  std::string out_dir;       // images are written under it with their "file" paths
  int samples_per_pixel = 4;
  int jpeg_quality = 92;
  // Textured faces show their texture unlit (see Look::textures_are_captured): right for a
  // reconstruction's textures, cut from photographs. false re-lights them as albedo.
  bool textures_are_captured = true;
  uint64_t seed = 1;
};

// Returns the number of images written; throws std::exception with a readable message.
int RenderMesh(const RenderMeshOptions& options);

// A PLY or OBJ mesh as a simulator scene: shifted to a local frame around its centre, per-face
// `material` kept when it names a simulator material, procedural plaster otherwise. Meshes whose
// coordinates exceed 100 km are taken to be in EPSG:2326, smaller ones in a LOCAL frame.
Scene SceneFromMesh(const std::string& file);

}  // namespace citymesh::sim
