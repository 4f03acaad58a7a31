# The mesh stage: screened Poisson (PCL), trimming by point support, levels of detail (CGAL).
# PCL is confined to mesh.cc (kd-tree) and poisson.cc, CGAL to simplify.cc, so the heavy
# headers compile in three translation units.
# citymesh_evaluate_surface (tests, tool) is defined later, in worker/evaluate/, with the same
# condition; target names resolve at generation time.
if(TARGET citymesh_dense_cloud)
  citymesh_require_pcl()
  citymesh_require_cgal()
  add_citymesh_library(citymesh_mesh
    SOURCES mesh.cc poisson.cc simplify.cc tiles.cc
    DEPS citymesh_dense_cloud citymesh_worker_core absl::status absl::statusor
         nlohmann_json::nlohmann_json
    PRIVATE_DEPS pcl_surface pcl_kdtree pcl_common CGAL::CGAL TBB::tbb absl::strings)

  add_citymesh_test(mesh mesh SOURCES mesh_test.cc TIMEOUT 180
    DEPS citymesh_mesh citymesh_evaluate_surface CLI11::CLI11)
  add_citymesh_test(mesh tiles SOURCES tiles_test.cc
    DEPS citymesh_mesh citymesh_evaluate_surface)

  # Developer tool: meshes a cloud, or a cloud sampled from a true mesh, and measures the result
  # against the true mesh (distances, area inside a box, time). Not part of the pipeline.
  add_citymesh_executable(mesh_probe SOURCES mesh_probe.cc
    DEPS citymesh_mesh citymesh_evaluate_surface CLI11::CLI11)
endif()
