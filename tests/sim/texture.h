// Image textures of external scenes (textured OBJ, glTF): a mip pyramid in linear RGB and a
// trilinear lookup at the level that matches the pixel footprint on the surface.
#pragma once

#include <opencv2/core.hpp>
#include <string>

#include "tests/sim/materials.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

// From an 8-bit sRGB image (BGR as OpenCV reads it, or RGB with rgb_order), any channel count
// of 1, 3 or 4 (alpha ignored).
Texture MakeTexture(const cv::Mat& image, const std::string& name, bool rgb_order = false);

// Albedo at a position in level-0 texels (x right, y down; wraps around like glTF's REPEAT) and
// a fractional mip level (0 = full resolution).
Rgb SampleTexture(const Texture& texture, const Vec2& px, float level);

}  // namespace citymesh::sim
