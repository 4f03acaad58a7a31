# The evaluate stage's measurements (DESIGN.md §3): pose error against truth so far.
add_citymesh_library(citymesh_evaluate
  SOURCES pose_error.cc
  DEPS absl::status absl::statusor Eigen3::Eigen nlohmann_json::nlohmann_json)
add_citymesh_test(evaluate pose_error SOURCES pose_error_test.cc DEPS citymesh_evaluate)

# Point-to-mesh distances (CGAL AABB tree, TBB), their statistics and mesh area inside a box: the
# report's cloud-to-mesh figures and the mesh stage's tests. A library of its own so that
# citymesh_evaluate's users do not pay for CGAL.
if(TARGET citymesh_dense_cloud)
  citymesh_require_cgal()
  add_citymesh_library(citymesh_evaluate_surface
    SOURCES surface_distance.cc
    DEPS citymesh_dense_cloud absl::status absl::statusor Eigen3::Eigen
         nlohmann_json::nlohmann_json
    PRIVATE_DEPS CGAL::CGAL TBB::tbb absl::strings)
  add_citymesh_test(evaluate surface_distance SOURCES surface_distance_test.cc TIMEOUT 120
    DEPS citymesh_evaluate_surface)
endif()
