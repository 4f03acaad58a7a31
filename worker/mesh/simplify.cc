// Levels of detail by CGAL edge collapse. The only translation unit of the mesh stage that
// includes CGAL, so its templates compile once.
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/orient_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Polygon_mesh_processing/repair_polygon_soup.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/Constrained_placement.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/Count_ratio_stop_predicate.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/LindstromTurk_placement.h>
#include <CGAL/Surface_mesh_simplification/edge_collapse.h>

#include <array>
#include <exception>
#include <vector>

#include "absl/strings/str_cat.h"
#include "worker/mesh/mesh.h"

namespace citymesh::mesh {
namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
namespace PMP = CGAL::Polygon_mesh_processing;
namespace SMS = CGAL::Surface_mesh_simplification;

}  // namespace

absl::StatusOr<dense::TriangleMesh> SimplifyMesh(const dense::TriangleMesh& mesh,
                                                 int64_t target_faces,
                                                 const std::vector<SeamPlane>& fixed_planes) {
  if (mesh.faces.empty()) return absl::InvalidArgumentError("cannot simplify an empty mesh");
  if (target_faces < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("target_faces must be at least 1, got ", target_faces));
  }
  try {
    std::vector<Point> points;
    points.reserve(mesh.vertices.size());
    for (const auto& v : mesh.vertices) points.emplace_back(v.x(), v.y(), v.z());
    std::vector<std::array<std::size_t, 3>> polygons;
    polygons.reserve(mesh.faces.size());
    for (const auto& f : mesh.faces) {
      if (f[0] >= points.size() || f[1] >= points.size() || f[2] >= points.size()) {
        return absl::InvalidArgumentError("mesh face indexes a vertex that does not exist");
      }
      polygons.push_back({f[0], f[1], f[2]});
    }
    // Poisson output after trimming can hold non-manifold vertices and edges; the soup functions
    // remove degenerate faces and split such spots, which edge collapse requires.
    PMP::repair_polygon_soup(points, polygons);
    PMP::orient_polygon_soup(points, polygons);
    SurfaceMesh surface;
    PMP::polygon_soup_to_polygon_mesh(points, polygons, surface);
    const double faces = static_cast<double>(surface.number_of_faces());
    if (faces < 1) return absl::InvalidArgumentError("mesh has no valid face to simplify");
    if (static_cast<double>(target_faces) < faces) {
      // Edges and faces of a triangle mesh fall in proportion, so a face ratio is an edge ratio.
      SMS::Count_ratio_stop_predicate<SurfaceMesh> stop(static_cast<double>(target_faces) / faces);
      if (fixed_planes.empty()) {
        SMS::edge_collapse(surface, stop);
      } else {
        // Seam vertices (on a seam plane, where the clipping put them exactly) must stay, so the
        // neighbouring tile's level still meets them. Every edge that touches one is kept: an
        // edge next to a kept one collapses onto their common vertex (Constrained_placement).
        // Keeping only the edges along the seam is not enough: on a wall the seam vertices lie
        // on a straight line, and collapsing the next row onto them leaves triangles of three
        // seam vertices, flat in the seam plane.
        const auto on_seam = [&](const Point& p) {
          for (const SeamPlane& plane : fixed_planes) {
            if (p[plane.axis] == plane.value) return true;
          }
          return false;
        };
        auto constrained =
            surface.add_property_map<SurfaceMesh::Edge_index, bool>("e:seam", false).first;
        for (auto e : surface.edges()) {
          constrained[e] = on_seam(surface.point(surface.source(surface.halfedge(e)))) ||
                           on_seam(surface.point(surface.target(surface.halfedge(e))));
        }
        SMS::Constrained_placement<SMS::LindstromTurk_placement<SurfaceMesh>, decltype(constrained)>
            placement(constrained);
        SMS::edge_collapse(
            surface, stop,
            CGAL::parameters::edge_is_constrained_map(constrained).get_placement(placement));
      }
    }
    surface.collect_garbage();

    dense::TriangleMesh out;
    out.comments = mesh.comments;
    out.vertices.reserve(surface.number_of_vertices());
    for (auto v : surface.vertices()) {
      const Point& p = surface.point(v);
      out.vertices.emplace_back(p.x(), p.y(), p.z());
    }
    out.faces.reserve(surface.number_of_faces());
    for (auto f : surface.faces()) {
      std::array<uint32_t, 3> ids{};
      int k = 0;
      for (auto v : CGAL::vertices_around_face(surface.halfedge(f), surface)) {
        if (k < 3) ids[k] = static_cast<uint32_t>(v.idx());
        ++k;
      }
      if (k == 3) out.faces.push_back(ids);
    }
    return out;
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("CGAL simplification failed: ", e.what()));
  }
}

}  // namespace citymesh::mesh
