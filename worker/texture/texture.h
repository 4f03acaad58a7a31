// The `texture` stage (DESIGN.md §3, paper 2.4, issue [E] item 1): textures the mesh stage's
// mesh (and its levels of detail) from the images of the adjusted model.
//
//   1. candidates   per face and image: the face lies in front of the camera, all three corners
//                   project inside the image on usable (mask = 255) pixels, the face is seen at
//                   most acos(min_cos_view_angle) off its normal, the image's pose is known well
//                   enough there (sfm/image_sigma.json: fx·(σ_centre / distance + σ_rotation)
//                   ≤ max_pose_sigma_px; terrestrial images the adjustment could only place by
//                   GNSS have metres of σ and would paste their pixels metres off), and rays
//                   from the camera centre to four points of the face reach it unoccluded
//                   (Embree, visibility.h). The
//                   data cost is 1 − area / best area, area = the face's projected area in pixels
//                   (resolution and frontality in one number).
//   2. consistency  per face with ≥ 3 candidates, mean shift on the candidates' mean colours;
//                   candidates far from the mode (a pedestrian or car in front of a wall in
//                   that view only) are dropped (Waechter et al. 2014, §5.1, simplified).
//   3. labelling    Potts model over edge-adjacent faces, E = Σ D(f, l_f) + λ Σ [l_f ≠ l_g],
//                   minimised by iterated conditional modes from the best-view labelling.
//                   Waechter et al. use graph cuts (alpha expansion); ICM finds a local minimum,
//                   which on city meshes removes the speckle of single faces taking another view,
//                   the effect that matters for seams. Documented as such in texture.json.
//   4. charts       connected faces with one label form a chart: the image region under the
//                   chart's projection (+ padding of real image pixels, against bleeding across
//                   charts under mip-mapping), downscaled when the view is finer than
//                   min_texel_size_m. The UVs are the corners' projections through the full
//                   camera model (distortion included), so no undistorted image is needed.
//   5. levelling    global seam levelling (Waechter et al. §5.2): one colour offset per
//                   (vertex, chart) minimising Σ_seams (f_l + g_l − f_r − g_r)² +
//                   levelling_smoothness · Σ_chart edges (g_i − g_j)², solved with Eigen's
//                   sparse LDLT per channel; the offsets are interpolated over each triangle and
//                   added to its texels. Seam gaps far above the median (real edges along the
//                   seam, misregistration) are left out of the fit.
//   5b. blending    local blending at patch borders (Waechter et al. §5.2, second half): along
//                   every seam both charts are pulled to the mean of the two sides, and the
//                   pull fades out over blend_width_px texels into each chart as a harmonic
//                   (Laplace) field. That is Poisson editing with the chart's own gradients as
//                   guidance: the texture inside keeps its detail, the seam loses its step.
//                   Gaps above max_blend_gap (a real edge along the seam, misregistration) are
//                   not blended, for the same reason as in levelling.
//   6. atlases      charts shelf-packed into atlases of at most max_atlas_size_px², as many as
//                   needed, JPEG-encoded. Faces no image sees get a flat colour (their textured
//                   neighbours', spread over the mesh) from small solid charts.
//
// Output (output_dir/texture/): mesh.obj + mesh.mtl + mesh_atlas<i>.jpg, and mesh_lod<k>.obj ...
// for each LOD, written by exporter::WriteObj (local frame, z up, the vertices of the input mesh
// in their order); exporter::ReadObj reads them back for the export stage.
#pragma once

#include <Eigen/Core>
#include <array>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "opencv2/core.hpp"
#include "worker/core/progress.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/export/glb.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::texture {

struct TextureOptions {
  // Longer image side used for texturing; larger images are area-downscaled when loaded.
  int max_image_size_px = 4096;
  // cos of the largest angle between a face's normal and the direction to the camera (0.2 ≈
  // 78°): more grazing views stretch a few pixels over the face.
  double min_cos_view_angle = 0.2;
  // Largest pose uncertainty of a view, projected onto the face, in pixels of the loaded image.
  double max_pose_sigma_px = 2.0;
  // Charts whose view is finer than this (metres per pixel on the surface) are downscaled to it:
  // a backpack image 2 m from a wall gives 2 mm texels nobody needs in a city model. Each LOD k
  // uses min_texel_size_m · 2^k.
  double min_texel_size_m = 0.01;
  // Potts weight λ against data costs in [0, 1]: with 1, a face takes its neighbours' view
  // unless its own best view is much better.
  double smoothness = 1.0;
  int max_potts_iterations = 20;
  bool photo_consistency = true;
  // Mean-shift kernel σ on mean face colours (RGB in [0, 1]); candidates further than
  // 2.5 σ from the mode are dropped.
  double photo_consistency_sigma = 0.1;
  bool seam_levelling = true;
  double levelling_smoothness = 10.0;  // weight of the within-chart smoothness (1/λ of Waechter)
  bool seam_blending = true;
  int blend_width_px = 8;       // texels over which the seam correction fades out
  double max_blend_gap = 40.0;  // RGB distance (0..255 units) above which a seam stays as it is
  int max_atlas_size_px = 8192;        // atlases are at most this wide and high
  int padding_px = 4;                  // real image texels around every chart
  int jpeg_quality = 90;
  bool texture_lods = true;    // also texture mesh_lod<k>.ply for the 3D Tiles levels
  absl::Status Check() const;  // names the field and the rule it breaks
};

// One image as the texture stage uses it: camera at the scale of `image` (distortion kept).
struct TextureView {
  std::string name;
  api::Platform platform = api::Platform::kAerial;
  sfm::Intrinsics intrinsics;
  sfm::Pose pose;  // local frame
  cv::Mat image;   // CV_8UC3 BGR
  cv::Mat mask;    // empty (all usable) or CV_8U of the image's size, 255 = usable
  // A-posteriori σ of the pose (sfm/image_sigma.json; 0 when unknown): norm of the centre's
  // σ (m) and of the rotation's σ (rad).
  double center_sigma_m = 0, rotation_sigma_rad = 0;
};

// A view that may texture a face.
struct FaceCandidate {
  int view = 0;
  float cost = 0;     // data cost in [0, 1): 1 − area / best area among the face's candidates
  float area_px = 0;  // projected area in the view's pixels
  Eigen::Vector3f mean_rgb = Eigen::Vector3f::Zero();  // mean colour on the face, [0, 1]
};

// Edge-adjacent faces: adjacency[f][e] is the face across edge e = (corner e, corner e+1), or −1
// at a border or a non-manifold edge (more than two faces), which smoothing then ignores.
std::vector<std::array<int, 3>> FaceAdjacency(const dense::TriangleMesh& mesh);

// Step 1 (with the visibility test): the candidates of every face, cost filled in.
std::vector<std::vector<FaceCandidate>> FaceCandidates(const TextureOptions& options,
                                                       const dense::TriangleMesh& mesh,
                                                       const std::vector<TextureView>& views);

// Step 2: drops photo-inconsistent candidates in place (costs renormalised); returns how many.
// Colours are compared relative to each view's mean colour (per-platform exposure and white
// balance differ by campaign, which is not an inconsistency).
int RejectInconsistentCandidates(const TextureOptions& options,
                                 std::vector<std::vector<FaceCandidate>>* candidates,
                                 const std::vector<TextureView>& views);

struct Labelling {
  std::vector<int> view;  // per face: chosen view index, −1 when no image sees the face
  int iterations = 0;     // ICM sweeps run
  double energy_initial = 0, energy_final = 0;  // Potts energy of best-view and final labels
};
// Step 3.
Labelling SelectViews(const TextureOptions& options, const std::vector<std::array<int, 3>>& adj,
                      const std::vector<std::vector<FaceCandidate>>& candidates);

struct AtlasSummary {
  int charts = 0;
  int solid_charts = 0;  // charts of faces no image sees
  int atlases = 0;
  std::vector<std::array<int, 2>> atlas_size_px;  // width, height per atlas
  double texel_fill = 0;                          // share of atlas texels that lie in some chart
  int seam_vertices = 0;  // (vertex, chart) pairs with a levelling constraint
  int seam_outliers = 0;  // seam constraints left out as real edges (atlas.cc LevelSeams)
  double seam_rms_before = 0, seam_rms_after = 0;  // colour gap at seams, 0..255 units
  // Step 5b, measured on the charts' texels along the seams (after levelling → after blending),
  // on the seam samples with gaps ≤ max_blend_gap.
  int blend_texels = 0;         // texels changed by blending
  int blend_gaps_left_out = 0;  // seam samples above max_blend_gap
  double blend_rms_before = 0, blend_rms_after = 0;
  uint64_t jpeg_bytes = 0;
};
// Steps 4–6: the textured mesh (vertices and faces of `mesh`, corner UVs, atlases).
absl::StatusOr<exporter::ExportMesh> BuildTexturedMesh(
    const TextureOptions& options, double min_texel_size_m, const dense::TriangleMesh& mesh,
    const std::vector<TextureView>& views, const std::vector<std::array<int, 3>>& adj,
    const std::vector<std::vector<FaceCandidate>>& candidates, const Labelling& labels,
    AtlasSummary* summary);

struct MeshTextureSummary {
  std::string mesh;  // output name, e.g. "texture/mesh.obj"
  int faces = 0;
  int faces_textured = 0;  // faces with a view (the others get a flat colour)
  double mean_candidates = 0;
  int rejected_candidates = 0;
  int views_used = 0;
  int potts_iterations = 0;
  double potts_energy_initial = 0, potts_energy_final = 0;
  double min_texel_size_m = 0;
  AtlasSummary atlas;
  double seconds = 0;
};

struct TextureSummary {
  int views = 0;
  std::vector<MeshTextureSummary> meshes;  // full mesh first, then LODs
  double seconds = 0;
  nlohmann::json ToJson() const;
};

struct TextureInputs {
  const api::Block* block = nullptr;
  std::filesystem::path dataset_dir;        // block.json's folder: images and masks at block paths
  std::filesystem::path model_dir;          // COLMAP text model (sfm/), local frame
  std::filesystem::path mesh;               // mesh.ply, local frame
  std::vector<std::filesystem::path> lods;  // mesh_lod1.ply, ... (finer first)
  std::filesystem::path output_dir;         // texture/ is written below it
  // Pre-processing (issue 7): only these images may texture (the select stage's kept set),
  // when set; per image file a 1×256 CV_8UC3 colour table applied with cv::LUT on load (the
  // equalize stage).
  std::optional<std::set<std::string>> selected_images;
  std::map<std::string, cv::Mat> colour_luts;
};

// Every registered image of the model (of `selected`, when given), loaded at
// max_image_size_px with its mask and its colour table from `colour_luts` applied.
absl::StatusOr<std::vector<TextureView>> LoadViews(
    const TextureOptions& options, const api::Block& block,
    const std::filesystem::path& dataset_dir, const std::filesystem::path& model_dir,
    const std::optional<std::set<std::string>>& selected = std::nullopt,
    const std::map<std::string, cv::Mat>& colour_luts = {});

// Steps 1–6 for one mesh.
absl::StatusOr<exporter::ExportMesh> TextureMesh(const TextureOptions& options,
                                                 double min_texel_size_m,
                                                 const dense::TriangleMesh& mesh,
                                                 const std::vector<TextureView>& views,
                                                 MeshTextureSummary* summary);

absl::StatusOr<TextureSummary> RunTexture(const TextureOptions& options,
                                          const TextureInputs& inputs, Progress& progress);

}  // namespace citymesh::texture
