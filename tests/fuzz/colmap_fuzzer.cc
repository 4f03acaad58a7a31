// Fuzz target: the COLMAP text model reader (worker/sfm/adjust/colmap_model.*, ReadColmapText),
// which the dense and texture stages run on the sfm stage's model — and on a model a user
// brings from COLMAP itself. Input: cameras.txt, images.txt and points3D.txt, in that order,
// separated by lines "====" (a missing part is an empty file). Each image is also turned into a
// pose (ColmapImage::ToPose), as the stages do. Findings besides crashes and sanitizer reports:
// an error that is neither InvalidArgument nor NotFound.
#include <cstdint>
#include <string>
#include <string_view>

#include "tests/fuzz/fuzz_util.h"
#include "worker/sfm/adjust/colmap_model.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const auto dir = citymesh::fuzz::ScratchDir() / "model";
  std::filesystem::create_directories(dir);
  const char* names[3] = {"cameras.txt", "images.txt", "points3D.txt"};
  size_t start = 0;
  for (const char* name : names) {
    std::string_view part;
    if (start <= input.size()) {
      size_t end = input.find("\n====\n", start);
      part = input.substr(start, end == std::string_view::npos ? std::string_view::npos
                                                              : end - start);
      start = end == std::string_view::npos ? input.size() + 1 : end + 6;
    }
    citymesh::fuzz::WriteFileOrDie(dir / name, part);
  }
  absl::StatusOr<citymesh::sfm::ColmapModel> model = citymesh::sfm::ReadColmapText(dir);
  if (!model.ok()) {
    CITYMESH_FUZZ_CHECK(absl::IsInvalidArgument(model.status()) ||
                            absl::IsNotFound(model.status()),
                        "ReadColmapText: %s", model.status().ToString().c_str());
    return 0;
  }
  for (const citymesh::sfm::ColmapImage& image : model->images) {
    citymesh::sfm::Pose pose = image.ToPose();
    (void)pose;
  }
  return 0;
}
